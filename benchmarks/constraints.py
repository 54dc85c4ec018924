"""What each constraint allows: mean allowed actions on the states the pilots visit.

Every pilot of the chosen population flies ``--episodes`` seeded episodes of ``sb3_hrlpc/LunarLanderTarget-v0``
alone (episode ``k`` uses seed ``seed + k``); the visited states are pooled, each pilot subsampled to the same
count. On those states the
script evaluates every member of ``graded_constraint_family(pilots)`` (with the optional ``pilots_or_safe`` union),
a few variants of the pilot sets (top-2, other tolerances) and, for reference, the paper's family
``pilot_constraint_family(pilot_population())`` on the standard population's own states. For each constraint it
reports the mean number of allowed actions, the share of states where it allows 1, 2, 3 and 4 actions, and the
share where it allows the default expert's action (``HeuristicPilot()``: how often the good action is within
reach; no member is built from the expert). It writes ``<out>.md`` and ``<out>.csv`` with the command.

Usage::

    python -m benchmarks.constraints --episodes 20
"""

from __future__ import annotations

import argparse
import csv
import shlex
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import sb3_hrlpc  # noqa: F401  (registers the env)
from sb3_hrlpc.constraints import (
    PilotSetConstraint,
    PolicyConstraint,
    graded_constraint_family,
    pilot_constraint_family,
)
from sb3_hrlpc.pilots import HeuristicPilot, flawed_pilot_population, pilot_population

COLUMNS = [
    "population",
    "constraint",
    "type",
    "n_states",
    "mean_allowed_actions",
    "share_1",
    "share_2",
    "share_3",
    "share_4",
    "expert_action_allowed",
]


def visited_states(pilots: list, episodes: int, seed: int) -> np.ndarray:
    """The states ``(N, 9)`` the pilots visit flying alone, with every pilot weighted equally.

    Each pilot's visited states are subsampled (seeded) to the size of the smallest pilot's, so that a pilot
    with long episodes (the timid one hovers to the timeout) does not outweigh the others.
    """
    env = gym.make("sb3_hrlpc/LunarLanderTarget-v0")
    pools = []
    for pilot in pilots:
        states = []
        for k in range(episodes):
            obs, _ = env.reset(seed=seed + k)
            pilot.reset(seed=seed + k)
            while True:
                states.append(obs)
                obs, _, terminated, truncated, _ = env.step(int(pilot.act(obs)))
                if terminated or truncated:
                    break
        pools.append(np.asarray(states, dtype=np.float32))
    env.close()
    size = min(len(pool) for pool in pools)
    rng = np.random.default_rng(seed)
    return np.concatenate([pool[rng.choice(len(pool), size, replace=False)] for pool in pools])


def describe_constraint(population: str, constraint: PolicyConstraint, states: np.ndarray) -> dict:
    """One row: how many actions ``constraint`` allows on ``states`` and how often it allows the expert's."""
    masks = constraint.mask(states)
    counts = masks.sum(axis=1)
    expert = HeuristicPilot().intended_action(states)
    return {
        "population": population,
        "constraint": constraint.name,
        "type": type(constraint).__name__,
        "n_states": len(states),
        "mean_allowed_actions": constraint.mean_allowed_actions(states),
        **{f"share_{n}": float(np.mean(counts == n)) for n in range(1, 5)},
        "expert_action_allowed": float(np.mean(masks[np.arange(len(states)), expert])),
    }


def to_markdown(rows: list[dict], command: str, seconds: float, episodes: int) -> str:
    lines = [
        "# What each constraint allows",
        "",
        f"Command: `{command}`",
        "",
        f"States: every pilot of the population flies {episodes} seeded episodes alone; each pilot's visited states "
        "are subsampled to the smallest pilot's count and pooled (every pilot weighs the same). `allowed` is "
        "`mean_allowed_actions` on them (1.00: a fixed policy); `1..4` the share of states "
        "where the constraint allows that many actions; `expert` the share where it allows the action of the "
        "default expert `HeuristicPilot()` (the good action is within reach; no constraint is built from the "
        f"expert). Wall time {seconds:.0f} s.",
        "",
    ]
    for population in dict.fromkeys(r["population"] for r in rows):
        subset = [r for r in rows if r["population"] == population]
        lines += [
            f"## {population} ({subset[0]['n_states']} states)",
            "",
            "| constraint | type | allowed | 1 | 2 | 3 | 4 | expert |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for r in subset:
            lines.append(
                f"| {r['constraint']} | {r['type']} | {r['mean_allowed_actions']:.2f} | {r['share_1']:.2f} | "
                f"{r['share_2']:.2f} | {r['share_3']:.2f} | {r['share_4']:.2f} | {r['expert_action_allowed']:.2f} |"
            )
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=20, help="seeded episodes per pilot")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    parser.add_argument("--out", default="benchmarks/results/constraints", help="output path without extension")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    command = " ".join(["python", "-m", "benchmarks.constraints", *(shlex.quote(a) for a in (argv or sys.argv[1:]))])
    start = time.perf_counter()

    flawed = flawed_pilot_population()
    states = visited_states(flawed, args.episodes, args.seed)
    members = graded_constraint_family(flawed, include_union_with_safety=True)
    members += [
        PilotSetConstraint(flawed, tolerance=0.1, name="all_pilots~0.1"),
        PilotSetConstraint(flawed, tolerance=0.5, name="all_pilots~0.5"),
        PilotSetConstraint(flawed, top_k=2, name="all_pilots@top2"),
        *(PilotSetConstraint([p], top_k=1) for p in flawed),
        *(PilotSetConstraint([p], tolerance=0.1) for p in flawed[:2]),
        *(PilotSetConstraint([p], tolerance=0.5) for p in flawed[:2]),
    ]
    rows = [describe_constraint("flawed_pilot_population", c, states) for c in members]

    standard = pilot_population()
    standard_states = visited_states(standard, max(1, args.episodes // 2), args.seed)
    rows += [describe_constraint("pilot_population", c, standard_states) for c in pilot_constraint_family(standard)]
    rows += [
        describe_constraint("pilot_population", c, standard_states) for c in graded_constraint_family(standard[:5])[1:3]
    ]
    seconds = time.perf_counter() - start

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.with_suffix(".csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=[*COLUMNS, "command"])
        writer.writeheader()
        writer.writerows({**row, "command": command} for row in rows)
    markdown = to_markdown(rows, command, seconds, args.episodes)
    out.with_suffix(".md").write_text(markdown + "\n")
    print(markdown)
    print(f"\nWrote {out.with_suffix('.csv')} and {out.with_suffix('.md')}")
    return rows


if __name__ == "__main__":
    main()
