"""``hrlpc play``: fly the lander yourself with the arrow keys, with the copilot or alone."""

from __future__ import annotations

import argparse
from typing import Any

from sb3_hrlpc.cli.common import (
    DEFAULT_OUT,
    CommandError,
    add_command,
    check_writable,
    non_negative_int,
    output_file,
    positive_int,
    random_seed,
)
from sb3_hrlpc.cli.copilot import add_copilot_options, copilot_options_given, load_copilot

KEYS_HELP = """\
keys (in the game window):
  UP       main engine (action 2)
  LEFT     left orientation engine: pushes the lander left (action 1)
  RIGHT    right orientation engine: pushes the lander right (action 3)
  (none)   engines off (action 0)
  ESC      quit (closing the window does the same)
When several arrow keys are held, the one pressed last wins. With a copilot, the status line shows your key, the
action applied and who is in control."""


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Add ``hrlpc play`` and its options to the subparsers ``sub``."""
    p = add_command(
        sub, "play", "fly the lander yourself with the arrow keys, with the copilot or alone", run, epilog=KEYS_HELP
    )
    add_copilot_options(p, required=False)
    p.add_argument("--solo", action="store_true", help="fly alone, without the copilot")
    p.add_argument("--episodes", type=non_negative_int, default=3, help="episodes to fly")
    p.add_argument("--seed", type=random_seed, default=0, help="seed of the first episode")
    p.add_argument("--max-steps", type=positive_int, help="end an episode after this many steps (default: none)")
    p.add_argument(
        "--log", type=output_file, default=f"{DEFAULT_OUT}/play_log.csv", help="CSV log the episodes are appended to"
    )
    p.add_argument(
        "--record",
        type=output_file,
        metavar="FILE",
        help="append each flight (observations, your actions, target, outcome) to FILE, JSON lines "
        "(sb3_hrlpc.demonstrations); train on them with hrlpc train --constraints-from FILE",
    )
    p.add_argument(
        "--save-decoder",
        type=output_file,
        metavar="FILE",
        help="with --decoder adaptive: save the decoder learned from your landings on the pad to FILE at the end "
        "(it needs 10 landings; a safe decoder file, e.g. me.decoder.zip), to fly with later: --decoder FILE",
    )
    return p


def run(args: argparse.Namespace) -> int:
    """Fly the lander with the arrow keys, with the copilot or alone."""
    from sb3_hrlpc.pilots.keyboard import NoDisplayError
    from sb3_hrlpc.shared_control.play import play

    if args.episodes == 0:
        written = f"; nothing written to {args.record}" if args.record else ""
        print(f"hrlpc play: --episodes 0, so no flight is flown{written}.")
        return 0
    if args.solo:
        ignored = copilot_options_given(args)
        if ignored:
            them = "it" if len(ignored) == 1 else "them"
            options = ", ".join(ignored)
            raise CommandError(f"--solo flies without the copilot, so {options} would do nothing: drop {them}.")
    for flag, path in (("--log", args.log), ("--record", args.record), ("--save-decoder", args.save_decoder)):
        if path:  # before any flight is flown, so that none is lost
            check_writable(path, flag, folder=False)
    if args.record:  # before any flight is flown, so that none is lost
        from sb3_hrlpc.demonstrations import check_flight_file

        try:
            check_flight_file(args.record)
        except ValueError as e:
            raise CommandError(f"--record: {e}") from None
    copilot = None if args.solo else load_copilot(args)
    learner = None if copilot is None else getattr(copilot.intent, "calibrated_decoder", None)
    if args.save_decoder and learner is None:
        raise CommandError(
            "--save-decoder saves what the copilot's decoder learned about you; fly with the copilot and "
            "--decoder adaptive."
        )
    try:
        rows = play(
            copilot,
            n_episodes=args.episodes,
            seed=args.seed,
            log_path=args.log,
            max_steps=args.max_steps,
            record_path=args.record,
        )
    except NoDisplayError as e:
        raise CommandError(str(e)) from None
    for row in rows:
        print(f"episode {row['episode']}: {row['outcome']} in {row['steps']} steps, return {row['return']}")
    print(f"Episodes appended to {args.log}")
    if args.save_decoder:
        try:
            learned = learner(0)
        except ValueError as e:
            print(f"No decoder saved: {e}")
        else:
            learned.save(args.save_decoder)
            print(f"The decoder learned from your landings is in {args.save_decoder} (fly with it: --decoder FILE)")
    if args.record and any(row["steps"] > 0 for row in rows):
        print(f"Flights appended to {args.record} (learn from them: hrlpc train --constraints-from {args.record})")
    elif args.record:
        print(f"No flight was flown, so nothing was written to {args.record}.")
    return 0
