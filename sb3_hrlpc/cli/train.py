"""``hrlpc train``: train HRLPC on LunarLanderTarget with the pilots' constraints."""

from __future__ import annotations

import argparse
import pathlib
import sys
from typing import Any

from sb3_hrlpc.cli.common import (
    DEFAULT_OUT,
    EXIT_INTERRUPTED,
    LOOSE_MEMBER_OPTIONS,
    MODEL_FILE,
    CommandError,
    add_command,
    check_writable,
    first_line,
    make_console,
    make_training_env,
    non_negative_int,
    output_folder,
    positive_int,
    random_seed,
    refuse_to_replace,
    write_through_partial,
)


def member_constraints(kind: str) -> list:
    from sb3_hrlpc.constraints import Unconstrained, graded_constraint_family, pilot_constraint_family
    from sb3_hrlpc.pilots import pilot_population

    if kind == "graded":
        return graded_constraint_family(pilot_population()[:5])
    if kind == "family":
        return pilot_constraint_family(pilot_population())
    if kind == "singles":
        return pilot_constraint_family(pilot_population(), unions=[])
    return [Unconstrained(4)]


def flight_file_constraints(paths: list[str], seed: int = 0) -> list:
    """One member set per flight file (its flights' top-1 and top-2 actions, fit with ``seed``), named after who
    flew, else after the file's stem (numbered where stems repeat too).

    :raises FileNotFoundError: when a file does not exist
    :raises ValueError: naming the file, when one holds no flights or is not a flight file
    """
    from sb3_hrlpc.constraints.demonstration import demonstration_constraints
    from sb3_hrlpc.demonstrations import read_flights

    per_file = [read_flights(path) for path in paths]  # its errors name the file and line
    sources = ["+".join(dict.fromkeys(f.pilot for f in flights)) for flights in per_file]
    if len(set(sources)) < len(sources):
        sources = [pathlib.Path(path).stem for path in paths]
    if len(set(sources)) < len(sources):
        sources = [f"{source}#{i + 1}" for i, source in enumerate(sources)]
    constraints = []
    for path, flights, source in zip(paths, per_file, sources):
        try:
            constraints += demonstration_constraints(flights, source=source, seed=seed)
        except ValueError as e:
            raise ValueError(f"{path}: {first_line(e)}") from None
    return constraints


def interrupted_checkpoint(model: Any, out: pathlib.Path) -> pathlib.Path:
    """Save a partly trained model beside (never over) the finished one."""
    path = out / f"hrlpc_model.interrupted_at_{model.num_timesteps}_steps.zip"
    model.save(path)
    return path


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Add ``hrlpc train`` and its options to the subparsers ``sub``."""
    p = add_command(
        sub,
        "train",
        "train HRLPC on LunarLanderTarget with the pilots' constraints",
        run,
        epilog=f"The model is written to OUT/{MODEL_FILE} when training ends, through a temporary file, so a crash\n"
        "never leaves half a model. An existing model is never replaced unless --overwrite is given. A run stopped\n"
        "by Ctrl-C or an error keeps its partly trained model as OUT/hrlpc_model.interrupted_at_<N>_steps.zip.",
    )
    p.add_argument("--timesteps", type=positive_int, default=200_000, help="training steps")
    p.add_argument(
        "--constraints",
        choices=["graded", "family", "singles", "unconstrained"],
        default="graded",
        help="members' constraints: graded (each of the first five pilots' acceptable actions, their unions, the "
        "safety rules and unconstrained), family (the paper's: each pilot's top-1 action and unions), singles (one "
        "per pilot) or one unconstrained member",
    )
    p.add_argument(
        "--paper-rule",
        dest="loose_member_options",
        action="store_false",
        help="train with the paper's rule alone: no exploration floor, bootstrap over each member's constraint, no "
        f"conservative term (default: {', '.join(f'{k}={v}' for k, v in LOOSE_MEMBER_OPTIONS.items())})",
    )
    p.add_argument(
        "--paper-settings",
        action="store_true",
        help="the paper's learner settings (learning rate 1e-4, batch 64, 128x128, gamma 0.99, target every 4 steps) "
        "instead of the tuned ones that learn this task (sb3_hrlpc.hrlpc.learner_settings: RL Zoo's rate, batch, "
        "gamma, exploration and width, updates after each episode)",
    )
    p.add_argument("--n-envs", type=positive_int, default=1, help="environments stepped together")
    p.add_argument(
        "--learning-starts", type=non_negative_int, default=1000, help="steps of warm-up before gradient updates"
    )
    p.add_argument(
        "--constraints-from",
        nargs="+",
        metavar="FLIGHTS",
        help="flight files (hrlpc play --record): add, for each file, two members whose constraints are learned from "
        "its flights (that person's top-1 and top-2 actions), beside the others (default: none)",
    )
    p.add_argument("--no-feedback", action="store_true", help="train on R_task alone (no HumanFeedback)")
    p.add_argument("--seed", type=random_seed, default=0, help="seed of the model and the environments")
    p.add_argument("--verbose", type=int, choices=[0, 1, 2], default=1, help="SB3 verbosity")
    p.add_argument("--progress-bar", action="store_true", help="show a progress bar")
    p.add_argument(
        "--out", type=output_folder, default=f"{DEFAULT_OUT}/train", help="folder for the model and TensorBoard logs"
    )
    p.add_argument("--overwrite", action="store_true", help=f"replace an existing OUT/{MODEL_FILE}")
    return p


def run(args: argparse.Namespace) -> int:
    """Train HRLPC; the model is written to ``--out``/hrlpc_model.zip only when training finishes."""
    from sb3_hrlpc import HRLPC
    from sb3_hrlpc.hrlpc.learner_settings import learner_settings

    console = make_console()
    out = pathlib.Path(args.out)
    final = out / MODEL_FILE
    refuse_to_replace([final], args.overwrite, "--out folder")
    check_writable(out)
    constraints = member_constraints(args.constraints)
    if args.constraints_from:  # the person's own flights: their top-1 and top-2 actions, beside the others
        try:
            constraints += flight_file_constraints(args.constraints_from, seed=args.seed)
        except (FileNotFoundError, ValueError) as e:
            raise CommandError(f"--constraints-from: {first_line(e)}") from None
    out.mkdir(parents=True, exist_ok=True)  # after the checks: a refused command leaves nothing behind
    env = make_training_env(args.seed, feedback=not args.no_feedback, n_envs=args.n_envs)
    model = HRLPC(
        "MlpPolicy",
        env,
        constraints=constraints,
        learning_starts=args.learning_starts,
        tensorboard_log=str(out / "tensorboard"),
        seed=args.seed,
        verbose=args.verbose,
        **(LOOSE_MEMBER_OPTIONS if args.loose_member_options else {}),
        **learner_settings("paper" if args.paper_settings else "tuned"),
    )
    settings = "the paper's" if args.paper_settings else "tuned"
    console.print(
        f"Training HRLPC with {len(model.members)} members ({settings} learner settings) for {args.timesteps} steps ..."
    )
    untouched = f" ({str(final)!r} is untouched)" if final.exists() else ""
    try:
        model.learn(args.timesteps, progress_bar=args.progress_bar, tb_log_name="hrlpc")
    except KeyboardInterrupt:
        checkpoint = interrupted_checkpoint(model, out)
        raise CommandError(
            f"interrupted after {model.num_timesteps} of {args.timesteps} steps; the partly trained model is kept as "
            f"{str(checkpoint)!r}{untouched}.",
            code=EXIT_INTERRUPTED,
        ) from None
    except Exception:
        checkpoint = interrupted_checkpoint(model, out)
        print(
            f"hrlpc train: training failed; the partly trained model is kept as {str(checkpoint)!r}.", file=sys.stderr
        )
        raise
    write_through_partial(model, final, partial=out / "hrlpc_model.partial.zip")  # SB3 keeps a .zip suffix
    console.print(f"Model saved to {final}")
    print(model.members_table())
    return 0
