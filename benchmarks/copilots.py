"""The paper's Fig. 4 with a Rainbow row: shared control with copilots built on different learners.

Each learner trains for ``--timesteps`` env steps per seed with the same (tuned) settings, on the env with the
human's feedback reward:

- ``HRLPC``: ``graded_constraint_family`` of the first five pilots (14 members) with the loose-member options, as
  ``benchmarks/train_copilot.py`` (``--hrlpc-model`` loads that benchmark's model for the first seed instead);
- ``QRDQN``: ``sb3_contrib.QRDQN``, unconstrained;
- ``Rainbow-style``: HRLPC's single ``Unconstrained`` member with double Q, dueling heads and 3-step returns
  (``benchmarks/beyond_pilots.py``'s ``RAINBOW_KWARGS``; no C51, noisy nets or prioritized replay).

Each becomes a copilot with ``SharedControlPolicy(model)``'s defaults (alpha 0.6, beta 0.6, the member's own action
on an override, the Bayesian decoder) and flies with the 12 volunteers and the literature's 4 surrogates,
``--episodes`` paired episodes per pilot (seeds 300000 + j), beside the pilots alone and each agent alone (told
the target). Statistics: mean over seeds with a 95% bootstrap interval over seeds (one seed: the mean over pilots).

Writes ``copilots.{md,csv}`` under ``--out``.

    python -m benchmarks.copilots --timesteps 80000 --seeds 0 --hrlpc-model benchmarks/results/models/copilot_hrlpc.zip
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
from sb3_contrib import QRDQN
from stable_baselines3.common.env_util import make_vec_env

import sb3_hrlpc  # noqa: F401  (registers the env)
from benchmarks.beyond_pilots import RAINBOW_KWARGS
from benchmarks.pilot_groups import surrogate_pilots
from benchmarks.settings import describe, hrlpc_kwargs, qrdqn_kwargs
from sb3_hrlpc import HRLPC, SharedControlPolicy
from sb3_hrlpc.cli.common import LOOSE_MEMBER_OPTIONS
from sb3_hrlpc.common.reporting import markdown_table
from sb3_hrlpc.constraints import Unconstrained, graded_constraint_family
from sb3_hrlpc.envs import HumanFeedback
from sb3_hrlpc.pilots import pilot_population, volunteer_population
from sb3_hrlpc.shared_control import evaluate_shared_control

LEARNERS = ("HRLPC", "QRDQN", "Rainbow-style")


def train(learner: str, seed: int, timesteps: int):
    """One learner, trained with the benchmarks' tuned settings."""
    env = make_vec_env(lambda: HumanFeedback(gym.make("sb3_hrlpc/LunarLanderTarget-v0")), n_envs=1, seed=seed)
    own = {"seed": seed, "buffer_size": 300_000}
    if learner == "QRDQN":
        model = QRDQN("MlpPolicy", env, **{**qrdqn_kwargs(), **own})
    elif learner == "Rainbow-style":
        model = HRLPC("MlpPolicy", env, [Unconstrained(4)], **RAINBOW_KWARGS, **{**hrlpc_kwargs(), **own})
    else:
        family = graded_constraint_family(pilot_population()[:5])
        model = HRLPC("MlpPolicy", env, family, **LOOSE_MEMBER_OPTIONS, **{**hrlpc_kwargs(), **own})
    return model.learn(timesteps)


def mean_ci(values: np.ndarray, rng: np.random.Generator) -> str:
    if len(values) == 1:
        return f"{values[0]:.3f}"
    boot = rng.choice(values, size=(2000, len(values))).mean(axis=1)
    return f"{values.mean():.3f} [{np.percentile(boot, 2.5):.3f}, {np.percentile(boot, 97.5):.3f}]"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=80_000, help="env steps per learner and seed")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--episodes", type=int, default=15, help="paired episodes per pilot and mode")
    parser.add_argument("--hrlpc-model", type=pathlib.Path, help="HRLPC's model for the first seed (train_copilot)")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path(__file__).parent / "results")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    command = "python -m benchmarks.copilots " + shlex.join(sys.argv[1:] if argv is None else argv)
    started = time.time()
    groups = {"volunteers": volunteer_population, "surrogates": surrogate_pilots}
    frames = []
    for i, seed in enumerate(args.seeds):
        for learner in LEARNERS:
            t0 = time.time()
            if learner == "HRLPC" and i == 0 and args.hrlpc_model is not None:
                model = HRLPC.load(args.hrlpc_model)
            else:
                model = train(learner, seed, args.timesteps)
            print(f"seed {seed} {learner}: trained in {time.time() - t0:.0f} s", flush=True)
            copilot = SharedControlPolicy(model)
            for group, pilots in groups.items():
                modes = ("pilot", "agent", "shared") if learner == LEARNERS[0] else ("agent", "shared")
                frame = evaluate_shared_control(copilot, pilots(), args.episodes, seed=300_000, modes=modes).to_frame()
                frame["mode"] = frame["mode"].map(
                    {"pilot": "pilot alone", "agent": f"{learner} alone (told the target)", "shared": learner}
                )
                frames.append(frame.assign(group=group, seed=seed, learner=learner))
    table = pd.concat(frames, ignore_index=True)
    args.out.mkdir(parents=True, exist_ok=True)
    table.to_csv(args.out / "copilots.csv", index=False)
    rng = np.random.default_rng(0)
    lines = [
        "# Shared control with copilots on different learners (the paper's Fig. 4, with a Rainbow row)",
        "",
        f"Command: `{command}` (wall time {time.time() - started:.0f} s, one CPU thread)",
        "",
        f"Learners: {args.timesteps} env steps per seed, seeds {args.seeds}, {describe()}. Copilots: "
        "`SharedControlPolicy(model)`'s defaults. Pilots: the 12 volunteers and the literature's 4 surrogates, "
        f"{args.episodes} paired episodes each (seeds 300000 + j). Rates: mean over pilots, then over seeds "
        "(95% bootstrap interval over seeds when there are several); fidelity = share of steps executing the "
        "pilot's own action.",
        "",
    ]
    for group in groups:
        part = table[table["group"] == group]
        per_seed = part.groupby(["mode", "seed"], sort=False)[["win_rate", "crash_rate", "fidelity"]].mean()
        rows = []
        for mode in part["mode"].unique():
            values = per_seed.loc[mode]
            rows.append({"mode": mode, **{c: mean_ci(values[c].to_numpy(), rng) for c in values.columns}})
        lines += [f"## {group}", "", markdown_table(pd.DataFrame(rows), index=False), ""]
    (args.out / "copilots.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
