"""How well can a decoder do on each pilot group if it *knows* the group's design? A reference, not a decoder to ship.

``intent.py`` measures decoders on pilots held out from their design and training. When they miss the target
(mean error at step 100 <= 0.10), is the information not there yet at step 100, or do the decoders fail to
generalise? This script gives each group decoders that are allowed to know it:

- ``bayes_oracle``: :class:`~sb3_hrlpc.shared_control.intent.BayesianIntentDecoder` whose pilot model *is* the
  group's own design (the exact control law, eps 0.3, repeat probability 0.5 like the default decoder);
- ``trajectory_in_design``: :class:`~sb3_hrlpc.shared_control.intent.TrajectoryIntentDecoder` trained on the
  group's own pilots (``--train-episodes`` rollouts, seeds 0 + i: other episodes than the test ones).

And one decoder that does not know the group, to see whether more designs in the model family generalise:

- ``population+other_design``: the default decoder's family (the 10 pilots of ``pilot_population()``) plus the
  *other* outside design (for ``held_out``, ``GlideSlopePilot``; for ``held_out_2``, Gymnasium's heuristic; for the
  volunteers, both), leave-one-design-out.

Both are evaluated on the test episodes of ``intent.py`` (seeds ``--test-seed`` + i, ``--episodes`` per pilot).
If they reach 0.10, the target is reachable in principle and the default decoder's miss is one of generalisation;
if they do not, the first 100 steps of these pilots do not carry the target to that precision.

Writes ``intent_bound.{md,csv}`` under ``--out``.

    python -m experiments.intent_bound --episodes 15 --train-episodes 600
"""

from __future__ import annotations

import argparse
import csv
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch as th

from benchmarks.intent import REPORT_STEPS, per_pilot_curves
from benchmarks.outside_pilots import GlideSlopePilot, OutsideExpert, held_out_pilots, held_out_pilots_2
from experiments.decoders.trajectory import train_trajectory_decoder
from sb3_hrlpc.common.reporting import markdown_table
from sb3_hrlpc.pilots import HeuristicPilot, pilot_population, volunteer_population
from sb3_hrlpc.shared_control.intent import (
    BayesianIntentDecoder,
    collect_pilot_rollouts,
    default_intent_decoder,
    target_errors,
)

RESULTS = Path(__file__).parent / "results"


class RowWise:
    """A pilot design's control law as a vectorised ``intended_action`` (one ``act`` call per row)."""

    def __init__(self, pilot: Any) -> None:
        self.pilot = pilot

    def intended_action(self, obs: np.ndarray) -> np.ndarray:
        return np.array([self.pilot.act(row) for row in obs], dtype=np.int64)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=15, help="test episodes per pilot")
    parser.add_argument("--train-episodes", type=int, default=600, help="in-design rollouts per group")
    parser.add_argument("--epochs", type=int, default=15, help="trajectory decoder training epochs")
    parser.add_argument("--test-seed", type=int, default=100_000, help="test episodes use test_seed + i")
    parser.add_argument("--out", type=Path, default=RESULTS, help="results folder")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    command = shlex.join(["python", "-m", "experiments.intent_bound", *(sys.argv[1:] if argv is None else argv)])
    started = time.perf_counter()
    horizon = max(REPORT_STEPS) + 1

    gym_design, glide_design = RowWise(OutsideExpert()), RowWise(GlideSlopePilot())
    #: group -> (its pilots, its own design, the outside designs it does not contain)
    groups = {
        "volunteers": (volunteer_population(), HeuristicPilot(), [gym_design, glide_design]),
        "held_out": (held_out_pilots(), gym_design, [glide_design]),
        "held_out_2": (held_out_pilots_2(), glide_design, [gym_design]),
    }
    rows = []
    for group, (pilots, design, others) in groups.items():
        test = collect_pilot_rollouts(pilots, args.episodes * len(pilots), seed=args.test_seed, max_steps=horizon)
        trajectory, _ = train_trajectory_decoder(
            pilots, n_episodes=args.train_episodes, seed=0, epochs=args.epochs, max_steps=300
        )
        decoders = {
            "default (bayes_population)": default_intent_decoder(),
            "bayes_oracle": BayesianIntentDecoder(design, epsilon=0.3, repeat_probability=0.5),
            "trajectory_in_design": trajectory,
            "population+other_design": BayesianIntentDecoder(
                [*pilot_population(), *others], epsilon=0.3, repeat_probability=0.5
            ),
        }
        for name, decoder in decoders.items():
            curves = per_pilot_curves(target_errors(decoder, test), test.pilot_names)
            mean = np.nanmean(np.stack([m for m, _ in curves.values()]), axis=0)
            rows.append(dict(group=group, decoder=name, **{f"step {s}": float(mean[s]) for s in REPORT_STEPS}))
            print(rows[-1], flush=True)

    with open(args.out / "intent_bound.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    lines = [
        "# Intent decoding with the pilots' design known: a reference for the held-out target",
        "",
        f"Command: `{command}` ({time.perf_counter() - started:.0f} s on one CPU thread)",
        "",
        "Mean absolute target error (observation units; pad half-width 0.2) averaged over each group's pilots, on "
        f"the test episodes of `intent.py` ({args.episodes} per pilot, seeds {args.test_seed} + i). "
        "`bayes_oracle`: the Bayesian decoder whose pilot model is the group's own design (volunteers: "
        "`HeuristicPilot()`; held_out: Gymnasium's heuristic; held_out_2: `GlideSlopePilot()`), eps 0.3, repeat "
        f"probability 0.5. `trajectory_in_design`: the trajectory decoder trained on {args.train_episodes} rollouts "
        "of the group's own pilots (seeds 0 + i). Neither can be shipped: each knows the pilots it is tested on. "
        "`population+other_design`: the default decoder's 10 pilot models plus the outside design(s) the group does "
        "not contain (held_out: `GlideSlopePilot()`; held_out_2: Gymnasium's heuristic; volunteers: both), "
        "leave-one-design-out.",
        "",
        markdown_table(pd.DataFrame(rows), index=False, floatfmt=".3f"),
        "",
    ]
    (args.out / "intent_bound.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
