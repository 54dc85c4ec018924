"""How well does each decoder know the target *while the copilot flies*? Target error in shared control.

Every decoder benchmark before this one (``intent.py``, ``intent_calibrated.py``, ``intent_from_use.py``,
``intent_gain_tolerant.py``) measures the target error on solo flights: the pilot flies alone and the decoder
watches. In shared control the copilot overrides part of the steps, so the states the decoder sees come from a
different flight, and a decoder that errs less on solo flights need not err less there (``docs/results.md``: the
adaptive and the gain-tolerant decoders). This script measures the error where it matters.

Each pilot of a group flies ``--episodes`` shared-control episodes in seed order (seeds ``--seed`` + j) with the
shipped copilot, one environment per pilot, told each outcome (as ``evaluate_shared_control`` does for a copilot
that learns from outcomes). At every step the copilot's decoded target (``policy.last_info["target_estimate"]``) is
compared with the episode's true target. Decoders (each remembering pilots, as the shipped one):

- ``default``: ``default_intent_decoder()``, the shipped copilot's decoder;
- ``gain_tolerant``: ``gain_tolerant_intent_decoder()``.

Reported per group: the mean error at steps 0-200 (over the episodes still running, then over the group's pilots),
win, crash and fidelity. Writes ``closed_loop_error.{md,csv}`` under ``--out``::

    python -m experiments.closed_loop_error --episodes 20 --workers 2
"""

from __future__ import annotations

import argparse
import copy
import shlex
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd
import torch as th

from benchmarks.intent import REPORT_STEPS
from benchmarks.pilot_groups import DECODING_GROUPS, PILOT_GROUPS
from benchmarks.shared_control import shipped_with_default_decoder
from sb3_hrlpc import SharedControlPolicy
from sb3_hrlpc.common.reporting import markdown_table
from sb3_hrlpc.envs import LunarLanderTarget, SharedAutonomyEnv
from sb3_hrlpc.shared_control.intent import gain_tolerant_intent_decoder, remembering_pilots

RESULTS = Path(__file__).parent / "results"
DECODERS = ("default", "gain_tolerant")


def copilot(decoder: str) -> SharedControlPolicy:
    if decoder == "default":
        return shipped_with_default_decoder()
    return SharedControlPolicy.pretrained(intent=remembering_pilots(gain_tolerant_intent_decoder()))


def fly_group(group: str, decoder: str, args: argparse.Namespace) -> list[dict]:
    """Every pilot of ``group`` flies its episodes in order, one environment each; one row per episode."""
    th.set_num_threads(1)
    pilots = PILOT_GROUPS[group]()
    policy = copilot(decoder)
    policy.reset_pilots(len(pilots))
    envs = [SharedAutonomyEnv(LunarLanderTarget(), copy.deepcopy(p)) for p in pilots]
    horizon = max(REPORT_STEPS) + 1
    episode = np.zeros(len(envs), dtype=int)
    obs = np.stack([env.reset(seed=args.seed)[0] for env in envs])
    start, active = np.ones(len(envs), dtype=bool), np.ones(len(envs), dtype=bool)
    errors = np.full((len(envs), horizon), np.nan)
    steps, kept = np.zeros(len(envs), dtype=int), np.zeros(len(envs), dtype=int)
    rows, state = [], None
    while active.any():
        human = np.array([env.pilot_action for env in envs])
        actions, state = policy.predict(obs, state=state, episode_start=start)
        estimates = np.asarray(policy.last_info["target_estimate"], dtype=np.float64)
        start[:] = False
        for i in np.flatnonzero(active):
            target = float(envs[i].full_observation[-1])
            if steps[i] < horizon:
                errors[i, steps[i]] = abs(estimates[i] - target)
            kept[i] += int(actions[i] == human[i])
            steps[i] += 1
            obs[i], _, terminated, truncated, info = envs[i].step(int(actions[i]))
            if terminated or truncated:
                rows.append(
                    dict(group=group, decoder=decoder, pilot=pilots[i].name, seed=args.seed + int(episode[i]),
                         outcome=info["outcome"], steps=int(steps[i]), kept=int(kept[i]),
                         **{f"error_{s}": errors[i, s] for s in REPORT_STEPS})
                )  # fmt: skip
                policy.observe_outcome(info["outcome"], env=i)
                episode[i] += 1
                if episode[i] < args.episodes:
                    envs[i].pilot = copy.deepcopy(pilots[i])
                    obs[i] = envs[i].reset(seed=args.seed + int(episode[i]))[0]
                    start[i] = True
                    errors[i], steps[i], kept[i] = np.nan, 0, 0
                else:
                    active[i] = False
    print(group, decoder, "done", flush=True)
    return rows


def summarise(episodes: pd.DataFrame) -> pd.DataFrame:
    """Per group and decoder: the mean error at the report steps (over running episodes, then pilots) and rates."""
    columns = [f"error_{s}" for s in REPORT_STEPS]
    per_pilot = episodes.groupby(["group", "decoder", "pilot"], sort=False)
    errors = per_pilot[columns].mean().groupby(["group", "decoder"], sort=False).mean()
    rates = per_pilot.apply(
        lambda e: pd.Series(
            dict(win_rate=(e["outcome"] == "landed").mean(), crash_rate=(e["outcome"] == "crashed").mean(),
                 fidelity=e["kept"].sum() / e["steps"].sum())
        )
    ).groupby(["group", "decoder"], sort=False).mean()  # fmt: skip
    table = errors.join(rates).reset_index()
    return table.rename(columns={f"error_{s}": f"step {s}" for s in REPORT_STEPS})


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=20, help="shared-control episodes per pilot")
    parser.add_argument("--seed", type=int, default=100_000, help="episode j of every pilot uses seed + j")
    parser.add_argument("--groups", nargs="+", default=list(DECODING_GROUPS), choices=list(PILOT_GROUPS))
    parser.add_argument("--workers", type=int, default=1, help="processes")
    parser.add_argument("--out", type=Path, default=RESULTS, help="results folder")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    args.out.mkdir(parents=True, exist_ok=True)
    command = shlex.join(["python", "-m", "experiments.closed_loop_error", *(sys.argv[1:] if argv is None else argv)])
    started = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        jobs = [pool.submit(fly_group, g, d, args) for g in args.groups for d in DECODERS]
        episodes = pd.DataFrame([row for job in jobs for row in job.result()])
    episodes.to_csv(args.out / "closed_loop_error.csv", index=False)
    table = summarise(episodes)
    lines = [
        "# The decoders' target error while the copilot flies (shared control)",
        "",
        f"Command: `{command}` ({time.perf_counter() - started:.0f} s, {args.workers} processes, one CPU thread each)",
        "",
        f"The shipped copilot, {args.episodes} shared-control episodes per pilot flown in order (seeds {args.seed} + "
        "j), told each outcome; `default`: its own decoder (`default_intent_decoder()`, remembering pilots); "
        "`gain_tolerant`: `gain_tolerant_intent_decoder()`, remembering pilots. Error: |decoded target - target| "
        "at that step of the episode (observation units; pad half-width 0.2), averaged over the episodes still "
        "running, then over the group's pilots. Fidelity: the share of steps that executed the pilot's own action.",
        "",
        markdown_table(table, index=False, floatfmt=".3f"),
        "",
    ]
    (args.out / "closed_loop_error.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
