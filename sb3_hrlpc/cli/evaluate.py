"""``hrlpc evaluate``: shared control with the 12 simulated volunteers, as tables, CSV and box plots."""

from __future__ import annotations

import argparse
import pathlib
from typing import Any

from sb3_hrlpc.cli.common import (
    DEFAULT_OUT,
    add_command,
    make_console,
    output_folder,
    positive_int,
    print_results,
)
from sb3_hrlpc.cli.copilot import add_copilot_options, load_copilot


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Add ``hrlpc evaluate`` and its options to the subparsers ``sub``."""
    evaluate = add_command(sub, "evaluate", "evaluate shared control with the 12 simulated volunteers", run)
    add_copilot_options(evaluate, required=False)
    evaluate.add_argument("--episodes", type=positive_int, default=20, help="episodes per volunteer and mode")
    evaluate.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    evaluate.add_argument(
        "--out", type=output_folder, default=f"{DEFAULT_OUT}/evaluate", help="folder for the CSV and the plot"
    )
    return evaluate


def run(args: argparse.Namespace) -> int:
    """Volunteers alone, the agent alone and shared control: tables, CSV and box plots."""
    from sb3_hrlpc.pilots import volunteer_population
    from sb3_hrlpc.shared_control.evaluation import evaluate_shared_control

    console = make_console()
    copilot = load_copilot(args)
    results = evaluate_shared_control(copilot, volunteer_population(), args.episodes, seed=args.seed, progress_bar=True)
    out = pathlib.Path(args.out)
    print_results(console, results, f"{copilot}, {args.episodes} episodes per pilot and mode")
    csv_path, plot_path = results.to_csv(out / "shared_control.csv"), results.plot(out / "shared_control.png")
    console.print(f"CSV: {csv_path}   plot: {plot_path}")
    return 0
