"""``hrlpc train-decoder``: train the LSTM intent decoder on pilot rollouts."""

from __future__ import annotations

import argparse
from typing import Any

from sb3_hrlpc.cli.common import (
    DEFAULT_OUT,
    CommandError,
    add_command,
    add_decoder_out,
    checked_out_file,
    first_line,
    make_console,
    positive_int,
    random_seed,
    write_through_partial,
)


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Add ``hrlpc train-decoder`` and its options to the subparsers ``sub``."""
    p = add_command(sub, "train-decoder", "train the LSTM intent decoder on pilot rollouts", run)
    p.add_argument("--episodes", type=positive_int, default=300, help="pilot episodes to train on")
    p.add_argument("--epochs", type=positive_int, default=20, help="training epochs")
    p.add_argument("--seed", type=random_seed, default=0, help="seed of the episodes and the network")
    add_decoder_out(p, f"{DEFAULT_OUT}/lstm.decoder.zip")
    return p


def run(args: argparse.Namespace) -> int:
    """Train the LSTM intent decoder; written to ``--out`` only when training finishes."""
    from sb3_hrlpc.pilots import pilot_population
    from sb3_hrlpc.shared_control.intent import train_lstm_decoder

    out = checked_out_file(args)
    try:
        decoder, history = train_lstm_decoder(
            pilot_population(), n_episodes=args.episodes, seed=args.seed, epochs=args.epochs, progress_bar=True
        )
    except ValueError as e:  # too few episodes to hold some out
        raise CommandError(f"--episodes {args.episodes}: {first_line(e)}") from None
    write_through_partial(decoder, out)
    make_console().print(
        f"LSTM intent decoder saved to {out}: held-out target error {history.initial_held_out_error:.3f} "
        f"untrained -> {history.final_held_out_error:.3f} after {args.epochs} epochs"
    )
    return 0
