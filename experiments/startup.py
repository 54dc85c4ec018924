"""How long ``hrlpc --help`` and a mistyped option take to answer: the lazy package import beside an eager one.

``import sb3_hrlpc`` loads ``HRLPC``, ``MaskableQRDQN`` and ``SharedControlPolicy`` on first use, so
that the command line answers ``--help`` and argument errors without loading torch and Stable-Baselines3. This
script times, in fresh interpreters, ``hrlpc --help`` as installed and the same with the algorithms imported first
(what every call cost before), ``--runs`` times each, and reports the median. Writes ``startup.md``::

    python -m experiments.startup --runs 5
"""

from __future__ import annotations

import argparse
import shlex
import statistics
import subprocess
import sys
import time
from pathlib import Path

RESULTS = Path(__file__).parent / "results"
HELP = "import sys; sys.argv = ['hrlpc', '--help']; {prefix}from sb3_hrlpc.cli import main; main(sys.argv[1:])"
CASES = {
    "hrlpc --help (lazy package import, as shipped)": HELP.format(prefix=""),
    "hrlpc --help after importing the algorithms (eager, as before)": HELP.format(
        prefix="import sb3_hrlpc.hrlpc, sb3_hrlpc.qrdqn_mask, sb3_hrlpc.shared_control.policy; "
    ),
}


def wall_time(code: str) -> float:
    started = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)
    return time.perf_counter() - started


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=5, help="fresh interpreters per case")
    parser.add_argument("--out", type=Path, default=RESULTS, help="results folder")
    args = parser.parse_args(argv)
    command = shlex.join(["python", "-m", "experiments.startup", *(sys.argv[1:] if argv is None else argv)])
    rows = []
    for name, code in CASES.items():
        times = [wall_time(code) for _ in range(args.runs)]
        rows.append(f"| {name} | {statistics.median(times):.2f} | {min(times):.2f} | {max(times):.2f} |")
    lines = [
        "# How long the command line takes to answer --help",
        "",
        f"Command: `{command}` (wall time of a fresh interpreter, {args.runs} runs per case, this 2-core machine)",
        "",
        "| case | median (s) | min (s) | max (s) |",
        "|---|---|---|---|",
        *rows,
        "",
    ]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "startup.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
