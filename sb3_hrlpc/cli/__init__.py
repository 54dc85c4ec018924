"""The ``hrlpc`` command line: one module per command (``add_parser(sub)`` and ``run(args)``). :func:`main` turns bad
arguments or files, failures and Ctrl-C into one line on stderr and an exit code; torch loads only when a command
runs, so ``hrlpc --help`` is fast."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from sb3_hrlpc.cli import calibrate, demo, evaluate, play, train, train_decoder, tune
from sb3_hrlpc.cli.common import EXIT_INTERRUPTED, CommandError, HelpFormatter, Parser, positive_int
from sb3_hrlpc.cli.copilot import load_decoder as _load_decoder  # noqa: F401  (the name the tests import)
from sb3_hrlpc.version import __version__

#: The commands, in the order ``hrlpc --help`` lists them.
COMMANDS = (demo, train, train_decoder, calibrate, evaluate, tune, play)


def build_parser() -> argparse.ArgumentParser:
    """Every command of ``hrlpc`` with its options (each command module adds its own)."""
    parser = Parser(
        prog="hrlpc",
        description="Human-in-the-loop RL with policy constraints (HRLPC) for shared autonomy.",
        formatter_class=HelpFormatter,
    )
    parser.add_argument("--threads", type=positive_int, default=1, help="torch threads (default: 1)")
    parser.add_argument("--version", action="version", version=f"hrlpc (sb3_hrlpc) {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="command")
    for command in COMMANDS:
        command.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``hrlpc`` with ``argv`` (default: ``sys.argv[1:]``); exit code 2: bad arguments or files, 1: a failed run
    (e.g. an unusable tuning storage), 130: Ctrl-C."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:  # --help, or a bad argument that argparse has already reported
        return int(e.code or 0) if not isinstance(e.code, str) else 2
    try:
        import torch

        torch.set_num_threads(args.threads)
        return int(args.func(args) or 0)
    except CommandError as e:
        print(f"hrlpc {args.command}: {e}", file=sys.stderr)
        return e.code
    except KeyboardInterrupt:
        print(f"hrlpc {args.command}: interrupted (Ctrl-C).", file=sys.stderr)
        return EXIT_INTERRUPTED


__all__ = ["COMMANDS", "CommandError", "build_parser", "main"]
