"""The ``hrlpc`` command line: ``demo``, ``train``, ``train-decoder``, ``calibrate``, ``evaluate``, ``tune``, ``play``.

Run ``hrlpc <command> --help`` for each command's options. Layout: one module per command, each with its
``add_parser(sub)`` (the command's options) and ``run(args)``; :mod:`~sb3_hrlpc.cli.copilot` holds the options that
build a copilot, which ``evaluate``, ``tune`` and ``play`` share, and :mod:`~sb3_hrlpc.cli.common` the argument
types and what the commands print. :func:`main` turns a mistake in the arguments, a file that cannot be used or
Ctrl-C into one line on stderr and an exit code (2: bad arguments or files, 1: a run that failed, 130: interrupted)
instead of a traceback. Nothing is imported from torch until a command runs, so ``hrlpc --help`` is fast.
"""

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
    """Run ``hrlpc`` with ``argv`` (default: ``sys.argv[1:]``) and return the exit code.

    Bad arguments and files are one line on stderr (exit 2), a tuning storage that cannot be used exit 1, Ctrl-C
    exit 130; ``--help`` prints the help (exit 0).
    """
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:  # --help, or a bad argument that argparse has already reported
        return int(e.code or 0) if not isinstance(e.code, str) else 2
    try:
        import torch

        # One thread: small networks and batched envs run faster without intra-op threading on few cores.
        torch.set_num_threads(args.threads)
        return int(args.func(args) or 0)
    except CommandError as e:
        print(f"hrlpc {args.command}: {e}", file=sys.stderr)
        return e.code
    except KeyboardInterrupt:
        print(f"hrlpc {args.command}: interrupted (Ctrl-C).", file=sys.stderr)
        return EXIT_INTERRUPTED


__all__ = ["COMMANDS", "CommandError", "build_parser", "main"]
