"""How well a constraint learned from N recorded flights matches the pilot who flew them.

For each known pilot (by default the expert ``pilot_01_expert`` and the noisy ``pilot_02_noisy``, whose recorded
actions include its random mistakes while its intended policy is a detuned expert's), the script records N solo
flights with :func:`sb3_hrlpc.demonstrations.record_flights` (the same format as ``hrlpc play --record``), fits a
:class:`~sb3_hrlpc.constraints.demonstration.DemonstrationConstraint` on them and measures it on the states of
held-out flights of the same pilot (other seeds) against the pilot's *intended* action ``pi(s)``:

- ``top1_agreement``: the share of held-out states where the classifier's most probable action is ``pi(s)``;
- ``allowed_top2`` / ``allowed_p10``: the share where ``pi(s)`` is allowed by the constraint with ``top_k=2`` /
  ``threshold=0.1``, beside ``actions_p10``, the mean number of actions the threshold constraint allows;
- ``majority``: the top-1 agreement of always answering the pilot's most common intended action (the floor).

Each (pilot, N) is repeated ``--repeats`` times with different flights and fit seeds; the table gives the mean
and the spread (min-max). Writes ``<out>.csv`` and ``<out>.md`` with the command line.

Usage::

    python -m benchmarks.demonstrations --flights 1 5 20 50 --repeats 2
"""

from __future__ import annotations

import argparse
import csv
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch as th

from sb3_hrlpc.constraints.demonstration import DemonstrationConstraint
from sb3_hrlpc.demonstrations import flight_arrays, record_flights
from sb3_hrlpc.pilots.populations import PILOT_SPECS

COLUMNS = [
    "pilot",
    "n_flights",
    "repeat",
    "train_steps",
    "top1_agreement",
    "allowed_top2",
    "allowed_p10",
    "actions_p10",
    "majority",
    "fit_seconds",
]


def build_pilot(name: str):
    """A fresh pilot of the pilot population by name."""
    for spec in PILOT_SPECS:
        if spec.name == name:
            return spec.build(name)
    raise SystemExit(f"Unknown pilot {name!r}; choose from {[spec.name for spec in PILOT_SPECS]}.")


def measure(pilot_name: str, n_flights: int, repeat: int, held_out: int, gradient_steps: int) -> dict:
    """Record, fit and score one (pilot, N, repeat)."""
    pilot = build_pilot(pilot_name)
    train = record_flights(pilot, n_flights, seed=100_000 * (repeat + 1))
    test_states, _ = flight_arrays(record_flights(build_pilot(pilot_name), held_out, seed=10_000_000))
    intended = np.asarray(pilot.intended_action(test_states.astype(np.float64)))
    start = time.perf_counter()
    constraint = DemonstrationConstraint.from_flights(train, top_k=1, gradient_steps=gradient_steps, seed=repeat)
    fit_seconds = time.perf_counter() - start
    rows = np.arange(len(intended))
    top1 = constraint.action_preferences(test_states).argmax(axis=1)
    top2 = constraint.with_allowance(top_k=2).mask(test_states)
    p10 = constraint.with_allowance(threshold=0.1).mask(test_states)
    return {
        "pilot": pilot_name,
        "n_flights": n_flights,
        "repeat": repeat,
        "train_steps": sum(f.steps for f in train),
        "top1_agreement": float(np.mean(top1 == intended)),
        "allowed_top2": float(np.mean(top2[rows, intended])),
        "allowed_p10": float(np.mean(p10[rows, intended])),
        "actions_p10": float(p10.sum(axis=1).mean()),
        "majority": float(np.bincount(intended, minlength=4).max() / len(intended)),
        "fit_seconds": fit_seconds,
    }


def _cell(group: list[dict], column: str) -> str:
    values = np.array([r[column] for r in group])
    return f"{values.mean():.3f} ({values.min():.3f}-{values.max():.3f})"


def summary(rows: list[dict]) -> list[str]:
    """Markdown table: one line per (pilot, N), mean and min-max over repeats."""
    lines = [
        "| pilot | N flights | steps | top-1 agreement | intended allowed (top-2) | intended allowed (p>=0.1) "
        "| actions allowed (p>=0.1) | majority floor |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    keys = sorted({(r["pilot"], r["n_flights"]) for r in rows}, key=lambda k: (k[0], k[1]))
    for pilot, n in keys:
        group = [r for r in rows if (r["pilot"], r["n_flights"]) == (pilot, n)]
        steps = int(np.mean([r["train_steps"] for r in group]))
        cells = " | ".join(_cell(group, c) for c in ("top1_agreement", "allowed_top2", "allowed_p10"))
        lines.append(
            f"| {pilot} | {n} | {steps} | {cells} "
            f"| {np.mean([r['actions_p10'] for r in group]):.2f} | {np.mean([r['majority'] for r in group]):.3f} |"
        )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--pilots", nargs="+", default=["pilot_01_expert", "pilot_02_noisy"])
    parser.add_argument("--flights", nargs="+", type=int, default=[1, 5, 20, 50], help="N values")
    parser.add_argument("--repeats", type=int, default=2, help="repeats per (pilot, N) with other flights")
    parser.add_argument("--held-out", type=int, default=20, help="held-out flights per pilot")
    parser.add_argument("--gradient-steps", type=int, default=1500, help="Adam updates of each fit")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "demonstrations")
    args = parser.parse_args()
    th.set_num_threads(1)
    command = " ".join(["python", "-m", "benchmarks.demonstrations", *(shlex.quote(a) for a in sys.argv[1:])])
    rows, start = [], time.perf_counter()
    for pilot in args.pilots:
        for n in args.flights:
            for repeat in range(args.repeats):
                row = measure(pilot, n, repeat, args.held_out, args.gradient_steps)
                rows.append(row)
                print(
                    f"{pilot} N={n} repeat={repeat}: top-1 {row['top1_agreement']:.3f}, "
                    f"top-2 allowed {row['allowed_top2']:.3f} ({row['fit_seconds']:.1f} s fit)",
                    flush=True,
                )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with open(args.out.with_suffix(".csv"), "w", newline="") as file:
        file.write(f"# {command}\n")
        writer = csv.DictWriter(file, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows({k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()} for r in rows)
    text = [
        "# Demonstration constraints: agreement with the demonstrating pilot",
        "",
        f"Command: `{command}` ({time.perf_counter() - start:.0f} s, one CPU thread).",
        "",
        f"Held-out states: {args.held_out} flights of the same pilot on other seeds. Mean over {args.repeats} "
        "repeats (other training flights and fit seeds), min-max in brackets. The intended action is the pilot's "
        "deterministic `intended_action`; the noisy pilot's recorded actions include its random mistakes.",
        "",
        *summary(rows),
        "",
    ]
    args.out.with_suffix(".md").write_text("\n".join(text))
    print("\n".join(text))


if __name__ == "__main__":
    main()
