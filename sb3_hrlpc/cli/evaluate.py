"""``hrlpc evaluate``: shared control with the 12 simulated volunteers, as tables, CSV and box plots."""

from __future__ import annotations

import argparse
import pathlib
from typing import Any

from sb3_hrlpc.cli.common import (
    DEFAULT_OUT,
    add_command,
    add_overwrite_option,
    check_writable,
    make_console,
    output_folder,
    positive_int,
    print_results,
    random_seed,
    refuse_to_replace,
)
from sb3_hrlpc.cli.copilot import add_copilot_options, load_copilot

#: What ``hrlpc evaluate`` writes in ``--out``: the results table and its box plots.
OUTPUTS = ("shared_control.csv", "shared_control.png")


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Add ``hrlpc evaluate`` and its options to the subparsers ``sub``."""
    p = add_command(sub, "evaluate", "evaluate shared control with the 12 simulated volunteers", run)
    add_copilot_options(p, required=False)
    p.add_argument("--episodes", type=positive_int, default=20, help="episodes per volunteer and mode")
    p.add_argument("--seed", type=random_seed, default=0, help="seed of the first episode")
    p.add_argument(
        "--out", type=output_folder, default=f"{DEFAULT_OUT}/evaluate", help="folder for the CSV and the plot"
    )
    add_overwrite_option(p, f"an existing {' or '.join(f'OUT/{name}' for name in OUTPUTS)}")
    return p


def run(args: argparse.Namespace) -> int:
    """Volunteers alone, the agent alone and shared control: tables, CSV and box plots."""
    from sb3_hrlpc.pilots import volunteer_population
    from sb3_hrlpc.shared_control.evaluation import evaluate_shared_control

    console = make_console()
    out = pathlib.Path(args.out)
    outputs = [out / name for name in OUTPUTS]
    copilot = load_copilot(args)
    refuse_to_replace(outputs, args.overwrite, "--out folder")  # before the evaluation, so none is lost
    check_writable(out)
    results = evaluate_shared_control(copilot, volunteer_population(), args.episodes, seed=args.seed, progress_bar=True)
    print_results(console, results, f"{copilot}, {args.episodes} episodes per pilot and mode")
    csv_path, plot_path = results.to_csv(outputs[0]), results.plot(outputs[1])
    console.print(f"CSV: {csv_path}   plot: {plot_path}")
    return 0
