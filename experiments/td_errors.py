"""Which elimination condition binds in a real run: the members' TD errors beside ``T_l``, their episodes beside
``T_n``.

HRLPC eliminates a member once its TD error ``delta_tau^k`` (normalised as ``td_error_scale`` says) has stayed below
``T_l`` over its last ``T_n`` explored episodes and a strictly looser active member has a higher mean return.
This script trains HRLPC on the feedback lander with the constraint family of the first ``--pilots`` pilots and
reports, per member, its explored episodes and the median and maximum TD error of its last ``--last`` episodes.
It writes ``<out>.md`` and ``<out>.csv`` with the command line.

Usage::

    python -m experiments.td_errors --timesteps 30000 --pilots 4
    python -m experiments.td_errors --timesteps 30000 --pilots 4 --stable-episodes 10 \
        --out experiments/results/td_errors_tn10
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

import sb3_hrlpc  # noqa: F401  (registers the env)
from sb3_hrlpc import HRLPC
from sb3_hrlpc.common.reporting import markdown_table
from sb3_hrlpc.constraints import pilot_constraint_family
from sb3_hrlpc.envs import HumanFeedback
from sb3_hrlpc.pilots import pilot_population

RESULTS = pathlib.Path(__file__).resolve().parent / "results"


def member_rows(model: HRLPC, last: int) -> list[dict]:
    """One row per member: episodes explored, and its last ``last`` TD errors' median and maximum."""
    rows = []
    for m in model.members:
        td = np.array(m.td_errors, dtype=float)
        td = td[~np.isnan(td)][-last:]  # episodes before the first update have no TD error (NaN)
        rows.append(
            dict(
                member=m.name,
                episodes=m.n_episodes,
                td_episodes=len(td),
                td_median=float(np.median(td)) if len(td) else float("nan"),
                td_max=float(td.max()) if len(td) else float("nan"),
                below_T_l=bool(len(td) and td.max() < model.stability_threshold),
                active=m.active,
                eliminated_at=("-" if m.eliminated_at_timestep is None else str(m.eliminated_at_timestep)),
                reason=m.eliminated_reason or "",
            )
        )
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=30_000, help="env steps of training")
    parser.add_argument("--pilots", type=int, default=4, help="the family of the first N pilots of the population")
    parser.add_argument("--last", type=int, default=10, help="TD errors of each member's last N episodes")
    parser.add_argument("--stable-episodes", type=int, default=None, help="T_n (HRLPC's default if not given)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the model and the env")
    parser.add_argument("--out", default=str(RESULTS / "td_errors"), help="output path without suffix")
    args = parser.parse_args(argv)
    th.set_num_threads(1)

    env = HumanFeedback(gym.make("sb3_hrlpc/LunarLanderTarget-v0"))
    constraints = pilot_constraint_family(pilot_population()[: args.pilots])
    kwargs = {} if args.stable_episodes is None else {"stable_episodes": args.stable_episodes}
    model = HRLPC("MlpPolicy", env, constraints, learning_starts=1000, seed=args.seed, verbose=0, **kwargs)
    start = time.perf_counter()
    model.learn(args.timesteps, progress_bar=True)
    seconds = time.perf_counter() - start

    frame = pd.DataFrame(member_rows(model, args.last))
    command = "python -m experiments.td_errors " + shlex.join(sys.argv[1:] if argv is None else argv)
    out = pathlib.Path(args.out)
    frame.assign(command=command).to_csv(out.with_suffix(".csv"), index=False)
    below = int(frame["below_T_l"].sum())
    lines = [
        "# TD errors beside the elimination thresholds",
        "",
        f"Command: `{command}`",
        "",
        f"HRLPC (T_n = {model.stable_episodes}, T_l = {model.stability_threshold}) on "
        "`HumanFeedback(LunarLanderTarget-v0)` with "
        f"`pilot_constraint_family(pilot_population()[:{args.pilots}])` ({model.n_members} members), "
        f"{model.num_timesteps} env steps, {model.n_finished_episodes} episodes, seed {args.seed}, {seconds:.0f} s. "
        f"TD error: `delta_tau^k` of the member's explored episodes (normalised: td_error_scale="
        f"{model.td_error_scale!r}), the last "
        f"{args.last} with a value.",
        "",
        markdown_table(frame, floatfmt=".4f", index=False),
        "",
        f"{below} of {model.n_members} members have all of their last {args.last} TD errors below T_l; the most "
        f"episodes one member explored: {int(frame['episodes'].max())} (stability needs T_n = "
        f"{model.stable_episodes}); members eliminated: {int((~frame['active']).sum())}.",
        "",
    ]
    out.with_suffix(".md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
