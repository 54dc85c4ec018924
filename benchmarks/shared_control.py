"""Shared control with the 12 simulated volunteers: human alone, agent alone and the pair, with a trained HRLPC.

Trains HRLPC (or loads ``--model``) on ``sb3_hrlpc/LunarLanderTarget-v0`` with the pilots' constraint family and the
human feedback reward, then evaluates, on the same seeded episodes for every volunteer:

- the volunteer alone, the agent alone (target known) and HRLPC shared control (default intent decoder, the
  paper's arbitration with ``--alpha``/``--beta``), for the best member and for the unconstrained member;
- the Reddy et al. (2018) arbitration on the same member and decoder, as the baseline shared controller.

Writes ``shared_control.{md,csv,png}`` under ``--out`` with the command that made them.

    python benchmarks/shared_control.py --timesteps 60000 --episodes 20
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

import gymnasium as gym
import pandas as pd
import torch as th
from stable_baselines3.common.env_util import make_vec_env

import sb3_hrlpc  # noqa: F401
from sb3_hrlpc import HRLPC, SharedControlPolicy
from sb3_hrlpc.common.reporting import markdown_table
from sb3_hrlpc.constraints import pilot_constraint_family
from sb3_hrlpc.envs import HumanFeedback
from sb3_hrlpc.pilots import pilot_population, volunteer_population
from sb3_hrlpc.shared_control import default_intent_decoder, evaluate_shared_control
from sb3_hrlpc.shared_control.evaluation import plot_rates


def train(timesteps: int, seed: int, path: pathlib.Path) -> HRLPC:
    env = make_vec_env(lambda: HumanFeedback(gym.make("sb3_hrlpc/LunarLanderTarget-v0")), n_envs=1, seed=seed)
    model = HRLPC(
        "MlpPolicy",
        env,
        constraints=pilot_constraint_family(pilot_population()),
        tensorboard_log=str(path.parent / "tensorboard"),
        seed=seed,
        verbose=1,
    )
    model.learn(timesteps, progress_bar=False, tb_log_name="shared_control_benchmark")
    model.save(path)
    return model


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--timesteps", type=int, default=60_000)
    parser.add_argument("--model", default=None, help="a trained HRLPC .zip (skip training)")
    parser.add_argument("--episodes", type=int, default=20, help="episodes per volunteer and mode")
    parser.add_argument("--alpha", type=float, default=0.6)
    parser.add_argument("--beta", type=float, default=0.3)
    parser.add_argument("--reddy-alpha", type=float, default=0.6, help="alpha of Reddy's rule (its own meaning)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="benchmarks/results")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    out = pathlib.Path(args.out)
    models = out / "models"
    models.mkdir(parents=True, exist_ok=True)
    started = time.time()
    if args.model:
        model = HRLPC.load(args.model)
    else:
        model = train(args.timesteps, args.seed, models / "hrlpc_shared_control.zip")
    train_s = time.time() - started
    print(model.members_table())

    volunteers = volunteer_population()
    eval_seed = args.seed + 100_000
    best = model.best_member().name
    frames = []
    for member in dict.fromkeys([best, "unconstrained"]):
        policy = SharedControlPolicy(model, args.alpha, args.beta, intent=default_intent_decoder(), member=member)
        modes = ("pilot", "agent", "shared") if member == best else ("agent", "shared")
        result = evaluate_shared_control(policy, volunteers, args.episodes, seed=eval_seed, modes=modes)
        frame = result.to_frame()
        frame["member"] = member
        frame["rule"] = frame["mode"].map({"shared": f"hrlpc a={args.alpha} b={args.beta}"}).fillna("-")
        frames.append(frame)
        reddy = SharedControlPolicy(
            model, args.reddy_alpha, 0.0, intent=default_intent_decoder(), member=member, rule="reddy"
        )
        frame = evaluate_shared_control(reddy, volunteers, args.episodes, seed=eval_seed, modes=("shared",)).to_frame()
        frame["member"] = member
        frame["rule"] = f"reddy a={args.reddy_alpha}"
        frames.append(frame)
    rows = pd.concat(frames, ignore_index=True)
    rows.loc[rows["mode"] == "pilot", "member"] = "-"
    rows.to_csv(out / "shared_control.csv", index=False)

    def label(r: pd.Series) -> str:
        if r["mode"] == "pilot":
            return "volunteer alone"
        if r["mode"] == "agent":
            return f"agent alone [{r['member']}]"
        return f"shared [{r['member']}] {r['rule']}"

    rows["setting"] = rows.apply(label, axis=1)
    plot_rates(rows, out / "shared_control.png", group="setting")
    summary = rows.groupby("setting", sort=False).agg(
        win_mean=("win_rate", "mean"),
        win_median=("win_rate", "median"),
        crash_mean=("crash_rate", "mean"),
        timeout_mean=("timeout_rate", "mean"),
        override=("override_rate", "mean"),
    )
    per_volunteer = rows.pivot_table(index="pilot", columns="setting", values="win_rate", sort=False)
    command = "python " + " ".join([sys.argv[0], *(argv if argv is not None else sys.argv[1:])])
    lines = [
        "# Shared control with the 12 simulated volunteers",
        "",
        f"Command: `{command}`",
        "",
        f"HRLPC: {len(model.members)} members (`pilot_constraint_family(pilot_population())`), trained "
        f"{model.num_timesteps} env steps with `HumanFeedback` (defaults: 128x128, 25 quantiles, batch 64, lr 1e-4, "
        f"updates after each episode), seed {args.seed}; training took {train_s:.0f} s. Best member: `{best}`.",
        f"Evaluation: {args.episodes} episodes per volunteer and mode, episode j with seed {eval_seed} + j for every "
        "volunteer and mode (paired). Intent decoder: `default_intent_decoder()` (Bayesian over the pilot population). "
        "Rates are fractions of episodes; `override` is the fraction of steps on which the applied action differed "
        "from the volunteer's.",
        "",
        "## Mean over volunteers",
        "",
        markdown_table(summary),
        "",
        "## Win rate per volunteer",
        "",
        markdown_table(per_volunteer, floatfmt=".2f"),
        "",
        f"Full rows (crash, timeout, off-target, steps, return, Wilson intervals): `shared_control.csv`. "
        f"Wall time {time.time() - started:.0f} s.",
    ]
    (out / "shared_control.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
