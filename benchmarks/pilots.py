"""Measure the simulated pilots: ``pilot_population()``, ``volunteer_population()``, ``flawed_pilot_population()``.

Every pilot flies the same seeded episodes of ``sb3_hrlpc/LunarLanderTarget-v0`` alone (episode ``k`` uses
seed ``seed + k`` for the env; the pilot's own generator gets a stream derived from it). For each pilot the
script reports the rate of each outcome (success = ``"landed"`` on the target, with a 95% Wilson interval),
the mean episode length and the mean return (R_task), and writes ``<out>.csv`` and ``<out>.md``, both with the
command line.

Usage::

    python -m benchmarks.pilots --episodes 200 --workers 2
    python -m benchmarks.pilots --episodes 200 --workers 2 --populations flawed --out benchmarks/results/pilots_flawed
"""

from __future__ import annotations

import argparse
import csv
import math
import multiprocessing
import shlex
import sys
import time
from collections import Counter
from pathlib import Path

import gymnasium as gym
import numpy as np

import sb3_hrlpc  # noqa: F401  (registers the env)
from sb3_hrlpc.envs import OUTCOMES
from sb3_hrlpc.pilots import run_episode
from sb3_hrlpc.pilots.populations import FLAWED_PILOT_SPECS, PILOT_SPECS, VOLUNTEER_SPECS

POPULATIONS = {"pilots": PILOT_SPECS, "volunteers": VOLUNTEER_SPECS, "flawed": FLAWED_PILOT_SPECS}
COLUMNS = [
    "population",
    "pilot",
    "description",
    "n_episodes",
    "success_rate",
    "success_ci_low",
    "success_ci_high",
    *(f"{outcome}_rate" for outcome in OUTCOMES[1:]),
    "mean_steps",
    "mean_return",
]


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a binomial proportion."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def measure(task: tuple[str, int, int, int]) -> dict:
    """Fly ``n_episodes`` seeded episodes with one pilot; return its row of the table."""
    population, index, n_episodes, seed = task
    spec = POPULATIONS[population][index]
    pilot = spec.build(spec.name)
    env = gym.make("sb3_hrlpc/LunarLanderTarget-v0")
    outcomes: Counter[str] = Counter()
    steps, returns = [], []
    for k in range(n_episodes):
        result = run_episode(pilot, env, seed=seed + k)
        outcomes[result.outcome] += 1
        steps.append(result.steps)
        returns.append(result.episode_return)
    env.close()
    low, high = wilson_interval(outcomes["landed"], n_episodes)
    row = {
        "population": population,
        "pilot": spec.name,
        "description": spec.description,
        "n_episodes": n_episodes,
        "success_rate": outcomes["landed"] / n_episodes,
        "success_ci_low": low,
        "success_ci_high": high,
    }
    row.update({f"{outcome}_rate": outcomes[outcome] / n_episodes for outcome in OUTCOMES[1:]})
    row.update({"mean_steps": float(np.mean(steps)), "mean_return": float(np.mean(returns))})
    return row


def to_markdown(rows: list[dict], command: str, seconds: float) -> str:
    """Render the rows as the markdown page written next to the CSV."""
    lines = [
        "# Simulated pilots alone on LunarLanderTarget-v0",
        "",
        f"Command: `{command}`",
        "",
        f"{rows[0]['n_episodes']} seeded episodes per pilot (the same seeds for every pilot); success = "
        "`landed` on the target (95% Wilson interval); rates are fractions of episodes; return is R_task. "
        f"Wall time {seconds:.0f} s.",
        "",
    ]
    titles = ["pilot", "kind", "success [95% CI]", "off target", "crashed", "out of bounds", "timeout"]
    header = "| " + " | ".join([*titles, "steps", "return"]) + " |"
    for population in dict.fromkeys(r["population"] for r in rows):
        lines += [f"## {population}", "", header, "|---|---|---|---|---|---|---|---|---|"]
        for r in (r for r in rows if r["population"] == population):
            lines.append(
                f"| {r['pilot']} | {r['description']} | {r['success_rate']:.2f} "
                f"[{r['success_ci_low']:.2f}, {r['success_ci_high']:.2f}] | "
                f"{r['landed_off_target_rate']:.2f} | "
                f"{r['crashed_rate']:.2f} | {r['out_of_bounds_rate']:.2f} | {r['timeout_rate']:.2f} | "
                f"{r['mean_steps']:.0f} | {r['mean_return']:.1f} |"
            )
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=200, help="seeded episodes per pilot")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    parser.add_argument("--workers", type=int, default=2, help="worker processes (1: no multiprocessing)")
    parser.add_argument(
        "--out", default="benchmarks/results/pilots", help="output path without extension (.csv and .md)"
    )
    parser.add_argument(
        "--populations",
        nargs="+",
        default=["pilots", "volunteers"],
        choices=sorted(POPULATIONS),
        help="which populations to fly (flawed: flawed_pilot_population(), written to pilots_flawed by convention)",
    )
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    command = " ".join(["python", "-m", "benchmarks.pilots", *(shlex.quote(a) for a in (argv or sys.argv[1:]))])

    tasks = [(pop, i, args.episodes, args.seed) for pop in args.populations for i in range(len(POPULATIONS[pop]))]
    start = time.perf_counter()
    if args.workers > 1:
        with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
            rows = pool.map(measure, tasks, chunksize=1)
    else:
        rows = [measure(task) for task in tasks]
    seconds = time.perf_counter() - start

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.with_suffix(".csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=[*COLUMNS, "command"])
        writer.writeheader()
        writer.writerows({**row, "command": command} for row in rows)
    markdown = to_markdown(rows, command, seconds)
    out.with_suffix(".md").write_text(markdown + "\n")
    print(markdown)
    print(f"\nWrote {out.with_suffix('.csv')} and {out.with_suffix('.md')}")
    return rows


if __name__ == "__main__":
    main()
