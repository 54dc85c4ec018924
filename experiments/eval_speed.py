"""Evaluation speed: steps/s of ``evaluate_shared_control`` beside raw ``env.step`` calls, in one process.

The raw rate is ``LunarLanderTarget.step`` with pre-drawn random actions (resetting when an episode ends). The
evaluation rate is env steps per second of :func:`~sb3_hrlpc.shared_control.evaluate_shared_control` in each mode,
with an HRLPC model of the paper's 15-member constraint family (untrained: inference costs the same) and the default
intent decoder, ``n_envs`` environments stepped together with one batched policy call per step. Target: the shared
mode at >= 0.5x the raw rate. Rounds are interleaved and medians reported.

    python -m experiments.eval_speed --episodes 16 --rounds 3
"""

from __future__ import annotations

import argparse
import pathlib
import platform
import sys
import time

import numpy as np
import pandas as pd
import torch as th

from sb3_hrlpc import HRLPC, SharedControlPolicy
from sb3_hrlpc.common.reporting import markdown_table
from sb3_hrlpc.constraints import pilot_constraint_family
from sb3_hrlpc.envs import LunarLanderTarget, SharedAutonomyEnv
from sb3_hrlpc.pilots import pilot_population, volunteer_population
from sb3_hrlpc.shared_control import default_intent_decoder, evaluate_shared_control


def raw_steps_per_second(n_steps: int, seed: int, with_pilot: bool) -> float:
    """Raw ``env.step`` calls: the bare lander, or the evaluation's world (the lander and a simulated volunteer)."""
    env = LunarLanderTarget()
    if with_pilot:
        env = SharedAutonomyEnv(env, volunteer_population()[0])
    actions = np.random.default_rng(seed).integers(0, 4, size=n_steps)
    env.reset(seed=seed)
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(int(action))
        if terminated or truncated:
            env.reset()
    return n_steps / (time.perf_counter() - start)


def evaluation_steps_per_second(policy: SharedControlPolicy, mode: str, episodes: int, n_envs: int, seed: int) -> float:
    pilots = volunteer_population()[:2]  # the first two volunteers are the best ones: long episodes
    start = time.perf_counter()
    result = evaluate_shared_control(policy, pilots, episodes, seed=seed, modes=(mode,), n_envs=n_envs)
    elapsed = time.perf_counter() - start
    return sum(e.steps for e in result.episodes) / elapsed


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=16, help="episodes per volunteer (2 volunteers) and round")
    parser.add_argument("--n-envs", type=int, default=32)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--raw-steps", type=int, default=20_000)
    parser.add_argument("--out", default="experiments/results")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    model = HRLPC("MlpPolicy", LunarLanderTarget(), constraints=pilot_constraint_family(pilot_population()), seed=0)
    policy = SharedControlPolicy(model, alpha=0.6, beta=0.3, intent=default_intent_decoder())
    bare, world = "raw LunarLanderTarget.step", "raw SharedAutonomyEnv.step (lander + simulated volunteer)"
    rates: dict[str, list[float]] = {bare: [], world: [], "pilot": [], "agent": [], "shared": []}
    for r in range(args.rounds):
        rates[bare].append(raw_steps_per_second(args.raw_steps, seed=r, with_pilot=False))
        rates[world].append(raw_steps_per_second(args.raw_steps, seed=r, with_pilot=True))
        for mode in ("pilot", "agent", "shared"):
            rates[mode].append(evaluation_steps_per_second(policy, mode, args.episodes, args.n_envs, seed=1000 * r))
    raw_bare, raw_world = float(np.median(rates[bare])), float(np.median(rates[world]))
    frame = pd.DataFrame(
        [
            {
                "what": name if name in (bare, world) else f"evaluate_shared_control, mode={name}",
                "steps/s (median)": float(np.median(values)),
                "rounds": ", ".join(f"{v:.0f}" for v in values),
                "ratio to bare lander": float(np.median(values)) / raw_bare,
                "ratio to world": float(np.median(values)) / raw_world,
            }
            for name, values in rates.items()
        ]
    )
    command = " ".join(["python", "-m", "experiments.eval_speed", *(argv if argv is not None else sys.argv[1:])])
    text = "\n".join(
        [
            "# Evaluation speed beside raw env.step",
            "",
            f"Command: `{command}`",
            "",
            f"{platform.machine()}, torch {th.__version__}, one torch thread, one process. HRLPC with "
            f"{len(model.members)} members (128x128, 25 quantiles), default intent decoder (Bayesian, 10 pilot "
            f"models x 41 targets), {args.n_envs} envs stepped together, 2 volunteers x {args.episodes} episodes per "
            f"mode and round, {args.rounds} interleaved rounds. Target: shared mode >= 0.5x raw. Two raw rates are "
            "given: the bare lander with random actions, and the world the evaluation steps (the lander with a "
            "simulated volunteer who computes a proposal every step, which no evaluation can skip).",
            "",
            markdown_table(frame, floatfmt=".2f", index=False),
            "",
        ]
    )
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "eval_speed.md").write_text(text)
    frame.to_csv(out / "eval_speed.csv", index=False)
    print(text)


if __name__ == "__main__":
    main()
