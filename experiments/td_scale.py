"""Which scale makes the paper's T_l = 0.0125 separate stable from unstable members: a measured calibration.

Trains HRLPC 40k steps (seed 0) on ``HumanFeedback(LunarLanderTarget)`` with seven members: ``Unconstrained``, the
first three pilots of ``pilot_population()`` alone, two of their unions, and ``expert_top2`` (the default expert's
two best-scored actions), with ``min_explore_share=0.5`` and ``bootstrap="supported"``. Every member's
per-episode TD error is kept raw, with the episode's mean ``|Q(s, a)|``; ``td_error_scale="value"`` is passed only
so that no elimination changes the run while the scales are compared (none is stable under it). Then each member's
greedy policy flies 20 episodes, and the last quarter of its TD errors is shown under the three normalisations:
the return range (``high - low`` of the episode returns), the episode's mean ``|Q|`` and the range of the one-step
rewards in the buffer. Writes ``td_scale.md`` and ``td_scale.csv`` (every TD error) under ``--out``.

    python -m experiments.td_scale --timesteps 40000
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

import sb3_hrlpc  # noqa: F401
from sb3_hrlpc import HRLPC
from sb3_hrlpc.common.reporting import markdown_table
from sb3_hrlpc.constraints import PilotSetConstraint, pilot_constraint_family
from sb3_hrlpc.envs import HumanFeedback
from sb3_hrlpc.pilots import HeuristicPilot, pilot_population


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=40_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path(__file__).parent / "results")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    command = "python -m experiments.td_scale " + shlex.join(sys.argv[1:] if argv is None else argv)
    family = pilot_constraint_family(pilot_population()[:3], unions=[(0, 1), (0, 1, 2)])
    family.append(PilotSetConstraint([HeuristicPilot("expert")], top_k=2, name="expert_top2"))
    env = HumanFeedback(gym.make("sb3_hrlpc/LunarLanderTarget-v0"))
    model = HRLPC(
        "MlpPolicy",
        env,
        constraints=family,
        buffer_size=200_000,
        seed=args.seed,
        min_explore_share=0.5,
        bootstrap="supported",
        td_error_scale="value",
        device="cpu",
        policy_kwargs=dict(net_arch=[128, 128]),
    )
    started = time.perf_counter()
    model.learn(args.timesteps)
    train_s = time.perf_counter() - started
    reward_scale, return_scale = model.reward_scale(), model.scheduler.scale
    rows, summary = [], []
    for m in model.members:
        for i, (raw, value) in enumerate(zip(m.raw_td_errors, m.value_scales, strict=True)):
            rows.append(dict(member=m.name, i=i, raw=raw, value_scale=value))
        e = gym.make("sb3_hrlpc/LunarLanderTarget-v0")
        landed = 0
        for j in range(20):
            obs, _ = e.reset(seed=900_000 + j)
            done = False
            while not done:
                action, _ = model.predict(obs, deterministic=True, member=m.index)
                obs, _, terminated, truncated, info = e.step(int(action))
                done = terminated or truncated
            landed += info["outcome"] == "landed"
        raw = np.asarray(m.raw_td_errors)
        value = np.asarray(m.value_scales)
        last = slice(-max(len(raw) // 4, 1), None)
        summary.append(
            dict(
                member=m.name,
                greedy_landed=landed / 20,
                td_episodes=len(raw),
                raw_last=float(np.median(raw[last])),
                abs_q_last=float(np.median(value[last])),
                by_return_range=float(np.median(raw[last]) / return_scale),
                by_abs_q=float(np.median(raw[last] / value[last])),
                by_reward_range=float(np.median(raw[last]) / reward_scale),
            )
        )
    args.out.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(rows).to_csv(args.out / "td_scale.csv", index=False)
    lines = [
        "# TD-error scale: which normalisation lets T_l = 0.0125 separate stable from unstable members",
        "",
        f"Command: `{command}`",
        "",
        f"{model.num_timesteps} env steps in {train_s:.0f} s, seed {args.seed}. Return range {return_scale:.1f}, "
        f"reward range (one-step rewards in the buffer) {reward_scale:.1f}. Columns: the median of the last quarter "
        "of each member's per-episode TD errors, raw and under each scale; `greedy_landed` over 20 episodes.",
        "",
        markdown_table(pd.DataFrame(summary), index=False, floatfmt=".4f"),
    ]
    (args.out / "td_scale.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
