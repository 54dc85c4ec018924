"""``hrlpc calibrate``: calibrate an intent decoder to one pilot (recorded flights, or a simulated pilot)."""

from __future__ import annotations

import argparse
import pathlib
from typing import Any

from sb3_hrlpc.cli.common import (
    DEFAULT_OUT,
    CommandError,
    add_command,
    add_decoder_out,
    checked_out_file,
    make_console,
    non_negative_int,
    positive_int,
    random_seed,
    write_through_partial,
)


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Add ``hrlpc calibrate`` and its options to the subparsers ``sub``."""
    p = add_command(
        sub,
        "calibrate",
        "calibrate an intent decoder to one pilot (a person's recorded flights, or a simulated pilot)",
        run,
        epilog="A person first flies alone with the pad shown and records it:\n"
        "  hrlpc play --solo --episodes 30 --record me.jsonl\n"
        "  hrlpc calibrate --flights me.jsonl --out me.decoder.zip\n"
        "  hrlpc play --decoder me.decoder.zip\n"
        "30 episodes measured well; with fewer than about 20 the default decoder is better (docs/results.md).",
    )
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--flights", nargs="+", metavar="FILE", help="flight files of hrlpc play --record (no default)")
    who.add_argument("--pilot", help="a simulated pilot by name, e.g. volunteer_11_late_noisy (no default)")
    p.add_argument("--episodes", type=positive_int, default=30, help="calibration episodes of --pilot")
    p.add_argument("--epochs", type=positive_int, default=40, help="passes over the calibration steps")
    p.add_argument("--max-steps", type=positive_int, default=300, help="steps of each episode used")
    p.add_argument("--seed", type=random_seed, default=0, help="seed of the calibration episodes and of the fit")
    p.add_argument(
        "--lags",
        type=positive_int,
        nargs="+",
        default=(),
        metavar="STEPS",
        help="also give the pilot model the states these many steps before (reaction delays, 50 steps per second; "
        "default: none)",
    )
    p.add_argument(
        "--population-weight",
        type=float,
        default=0.5,
        metavar="W",
        help="prior in [0, 1) that the pilot is one of the default decoder's pilot models; 0: the calibrated model "
        "alone (default: 0.5)",
    )
    p.add_argument(
        "--check-episodes",
        type=non_negative_int,
        default=10,
        help="with --pilot: episodes comparing the default and the calibrated decoder; 0: none (default: %(default)s)",
    )
    p.add_argument("--check-seed", type=random_seed, default=100_000, help="seed of the first check episode")
    add_decoder_out(p, f"{DEFAULT_OUT}/calibrated.decoder.zip")
    return p


def run(args: argparse.Namespace) -> int:
    """Calibrate an intent decoder to one pilot: recorded flights, or a simulated pilot's calibration episodes."""
    import numpy as np

    from sb3_hrlpc.demonstrations import read_flights
    from sb3_hrlpc.pilots import make_pilot
    from sb3_hrlpc.shared_control.intent import (
        CalibratedIntentDecoder,
        IntentDataset,
        collect_pilot_rollouts,
        default_intent_decoder,
        target_errors,
    )

    if not 0.0 <= args.population_weight < 1.0:  # before any episode is flown
        raise CommandError(
            f"--population-weight: must be in [0, 1) (the prior of the default decoder's pilot models; 0: the "
            f"calibrated model alone), got {args.population_weight}."
        )
    out = checked_out_file(args)
    console = make_console()
    pilot = None
    if args.flights:
        for name in args.flights:
            if not pathlib.Path(name).is_file():
                raise CommandError(f"--flights {name!r}: no such file (record one: hrlpc play --solo --record FILE).")
        try:
            flights = [f for f in read_flights(args.flights) if f.steps > 0]
        except ValueError as e:
            raise CommandError(str(e)) from None
        if not flights:
            raise CommandError(f"--flights {' '.join(args.flights)}: no recorded steps to calibrate on.")
        dataset = IntentDataset.from_flights(flights, max_steps=args.max_steps)
        source = f"{len(flights)} recorded flights of {', '.join(sorted(set(dataset.pilot_names)))}"
    else:
        try:
            pilot = make_pilot(args.pilot)
        except KeyError as e:
            raise CommandError(f"--pilot {args.pilot!r}: {e.args[0]}") from None
        dataset = collect_pilot_rollouts(
            [pilot],
            args.episodes,
            seed=args.seed,
            max_steps=args.max_steps,
            progress_bar=True,
            description="calibration",
        )
        last = args.seed + args.episodes - 1
        source = f"{args.episodes} calibration episodes of {args.pilot} (seeds {args.seed}..{last})"
    try:
        decoder, history = CalibratedIntentDecoder.fit(
            dataset, epochs=args.epochs, seed=args.seed, lags=args.lags, population_weight=args.population_weight
        )
    except ValueError as error:
        raise CommandError(str(error)) from None
    write_through_partial(decoder, out)
    console.print(
        f"Calibrated intent decoder saved to {out}: {source}, {history.n_steps} steps; the pilot model predicts "
        f"{history.accuracy:.0%} of the pilot's actions after {args.epochs} epochs; fitted repeat probability "
        f"rho = {history.repeat_probability:.2f} (the share of steps the pilot repeats its last action regardless)"
    )
    if pilot is not None and args.check_episodes:
        step = 100
        test = collect_pilot_rollouts([pilot], args.check_episodes, seed=args.check_seed, max_steps=step + 1)
        row = [float(np.nanmean(target_errors(d, test)[:, step])) for d in (default_intent_decoder(), decoder)]
        console.print(
            f"Check on {args.check_episodes} other episodes (seeds from {args.check_seed}): mean target error at step "
            f"{step} {row[0]:.3f} with the default decoder, {row[1]:.3f} calibrated (the pad's half-width is 0.2)"
        )
    console.print(f"Fly with it: hrlpc play --decoder {out}")
    return 0
