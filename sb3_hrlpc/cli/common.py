"""What the ``hrlpc`` commands share: exit codes and folders, the error a command raises, the argument types, the
parser's look, and the console and tables they print. Nothing here imports torch (``hrlpc --help`` stays fast)."""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import tempfile
from collections.abc import Sequence
from typing import Any

from sb3_hrlpc.common.seeding import MAX_SEED

#: Folder under which the commands write by default.
DEFAULT_OUT = "hrlpc_runs"
#: File name of the model that ``hrlpc train`` writes in ``--out``.
MODEL_FILE = "hrlpc_model.zip"
#: HRLPC's options for loose members that ``hrlpc train`` and ``hrlpc demo`` use (``--paper-rule`` turns them off;
#: the measurements behind them: docs/results.md).
LOOSE_MEMBER_OPTIONS = dict(min_explore_share=0.5, bootstrap="supported", conservative_weight=1.0)
#: Exit code of a run stopped by Ctrl-C (128 + SIGINT, as shells report it).
EXIT_INTERRUPTED = 130


class CommandError(Exception):
    """A mistake in what was asked (a bad option, an unusable file): one line on stderr, no traceback.

    :param message: what was wrong and what to do
    :param code: the exit code (2: bad arguments or files, :data:`EXIT_INTERRUPTED`: Ctrl-C)
    """

    def __init__(self, message: str, code: int = 2) -> None:
        super().__init__(message)
        self.code = code


def make_console() -> Any:
    from rich.console import Console

    # long paths stay whole (soft_wrap); outside a terminal (a log, CI) a wide page keeps the tables readable
    width = None if sys.stdout.isatty() or os.environ.get("COLUMNS") else 160
    return Console(soft_wrap=True, width=width)


def frame_table(frame: Any, title: str, headers: dict[str, str] | None = None, formats: dict | None = None) -> Any:
    """A rich table of ``frame``'s columns named in ``headers`` (default: all) whose text cells are never cut;
    ``formats``: column -> format spec (default ``.3f`` for floats)."""
    from pandas.api.types import is_numeric_dtype
    from rich import box
    from rich.table import Table

    headers = headers or {str(c): str(c) for c in frame.columns}
    formats = formats or {}
    columns = [c for c in frame.columns if str(c) in headers]
    table = Table(title=title, box=box.SIMPLE_HEAD, pad_edge=False)
    for column in columns:
        if not is_numeric_dtype(frame[column]):
            longest = max([len(str(v)) for v in frame[column]] + [len(headers[str(column)])])
            table.add_column(headers[str(column)], justify="left", no_wrap=True, min_width=longest)
        else:
            table.add_column(headers[str(column)], justify="right")
    for row in frame[columns].itertuples(index=False):
        cells = []
        for column, value in zip(columns, row):
            spec = formats.get(str(column), ".3f" if isinstance(value, float) else "")
            cells.append(format(value, spec) if spec else str(value))
        table.add_row(*cells)
    return table


#: Columns of the evaluation table (column -> header); the CSV holds every column.
EVALUATION_COLUMNS = {
    "pilot": "pilot",
    "mode": "mode",
    "win_rate": "win",
    "crash_rate": "crash",
    "timeout_rate": "timeout",
    "off_target_rate": "off target",
    "mean_steps": "steps",
    "mean_return": "return",
    "fidelity": "fidelity",
    "n_episodes": "episodes",
}
SUMMARY_COLUMNS = {
    "mode": "mode",
    "win_rate_mean": "win (mean)",
    "win_rate_median": "win (median)",
    "crash_rate_mean": "crash (mean)",
    "crash_rate_median": "crash (median)",
    "timeout_rate_mean": "timeout (mean)",
    "mean_steps_mean": "steps (mean)",
    "fidelity_mean": "fidelity (mean)",
}
_NUMBER_FORMATS = {"mean_steps": ".0f", "mean_return": ".1f", "mean_steps_mean": ".0f"}


def print_results(console: Any, results: Any, title: str) -> None:
    """The evaluation table (a row per pilot and mode) and the per-mode summary."""
    console.print(frame_table(results.to_frame(), title, EVALUATION_COLUMNS, _NUMBER_FORMATS))
    console.print(frame_table(results.summary_frame(), "Over pilots, per mode", SUMMARY_COLUMNS, _NUMBER_FORMATS))
    console.print("agent: the agent flies alone and is told the target (in shared control it infers the target)")
    console.print(
        "fidelity: share of steps on which the pilot's own action was executed (agent alone: its agreement with "
        "the pilot)"
    )


def make_training_env(seed: int, feedback: bool = True, n_envs: int = 1) -> Any:
    import gymnasium as gym
    from stable_baselines3.common.env_util import make_vec_env

    import sb3_hrlpc  # noqa: F401  (registers the env)
    from sb3_hrlpc.envs import HumanFeedback

    def make() -> gym.Env:
        env = gym.make("sb3_hrlpc/LunarLanderTarget-v0")
        return HumanFeedback(env) if feedback else env

    return make_vec_env(make, n_envs=n_envs, seed=seed)


def first_line(error: BaseException) -> str:
    text = error.args[0] if isinstance(error, KeyError) and error.args else error  # KeyError's str() adds quotes
    lines = str(text).strip().splitlines()
    return lines[0] if lines else type(error).__name__


def positive_int(text: str) -> int:
    """An integer >= 1 (argparse type)."""
    return _int(text, 1)


def non_negative_int(text: str) -> int:
    """An integer >= 0 (argparse type)."""
    return _int(text, 0)


def fraction(text: str) -> float:
    """A number in [0, 1], such as the thresholds alpha and beta (argparse type)."""
    value = _float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be between 0 and 1 (a fraction), got {text}")
    return value


def non_negative_float(text: str) -> float:
    """A finite number >= 0 (argparse type)."""
    value = _float(text)
    if not value >= 0.0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


def trust_beta(text: str) -> float | None:
    """``none`` (no trust) or ``beta_c`` in [0, 1], the cautious copilot's beta (argparse type)."""
    return None if text.strip().lower() == "none" else fraction(text)


def patience(text: str) -> int | None:
    """``never`` or a positive number of episodes (argparse type)."""
    return None if text.strip().lower() == "never" else positive_int(text)


def cost_memory(text: str) -> float | None:
    """``none`` (no cost budget) or a number in [0, 1), the budget's memory lambda (argparse type)."""
    if text.strip().lower() == "none":
        return None
    value = _float(text)
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"must be 'none' or a number in [0, 1), got {text}")
    return value


def random_seed(text: str) -> int:
    """A random seed: a whole number in [0, 2**32 - 1], what gymnasium, numpy and Optuna accept (argparse type)."""
    value = _int(text)
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"must be a whole number between 0 and {MAX_SEED}, got {text}")
    return value


def _int(text: str, low: int | None = None) -> int:
    try:
        value = int(text.replace("_", ""))
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None
    if low is not None and value < low:
        raise argparse.ArgumentTypeError(f"must be a whole number >= {low}, got {text}")
    return value


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None


def _no_file_above(text: str, made: str) -> str:
    """``text``, refused when its nearest existing parent is a file (nothing can be ``made`` below it)."""
    for parent in pathlib.Path(text).absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise argparse.ArgumentTypeError(f"{text!r} cannot be {made}: {str(parent)!r} is a file, not a folder")
            break
    return text


def output_folder(text: str) -> str:
    """A folder a command writes in: not a file, nor below one (argparse type; created when written)."""
    path = pathlib.Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a file; give a folder (it is created if missing)")
    return _no_file_above(text, "made")


def output_file(text: str) -> str:
    """A file a command writes: not a folder, nor below a file (argparse type)."""
    if pathlib.Path(text).is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a folder; give a file's path")
    return _no_file_above(text, "written")


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the layout of descriptions and epilogs; adds ``(default: ...)`` to every option that has one."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "default" in text or action.default in (None, argparse.SUPPRESS) or not action.option_strings:
            return text
        if isinstance(action, argparse._StoreTrueAction):  # a flag: off unless given
            return text
        return f"{text} (default: %(default)s)"


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line: ``hrlpc train: error: ... (see hrlpc train --help)``."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def add_command(sub: Any, name: str, help_text: str, run: Any, epilog: str | None = None) -> argparse.ArgumentParser:
    """Add the command ``name`` (run by ``run(args)``) to the subparsers ``sub``; ``--threads`` is accepted after it."""
    threads = Parser(add_help=False)
    threads.add_argument("--threads", type=positive_int, default=argparse.SUPPRESS, help="torch threads (default: 1)")
    parser = sub.add_parser(
        name, help=help_text, description=help_text, epilog=epilog, parents=[threads], formatter_class=HelpFormatter
    )
    parser.set_defaults(func=run)
    return parser


def check_writable(path: str | os.PathLike, flag: str = "--out", folder: bool = True) -> None:
    """Refuse, before any work, an output folder (or file) ``flag`` names that cannot be written: a
    :class:`CommandError` (a probe file tests the nearest existing folder)."""
    path = pathlib.Path(path)
    if not folder and path.is_file() and not os.access(path, os.W_OK):
        raise CommandError(f"{flag} {str(path)!r}: the file cannot be written (no permission); give another path.")
    existing = (path if folder else path.parent).absolute()
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    try:
        handle, probe = tempfile.mkstemp(prefix=".hrlpc_write_probe_", dir=existing)
    except OSError as e:
        raise CommandError(
            f"{flag} {str(path)!r} cannot be written: {str(existing)!r} does not take new files "
            f"({e.strerror or type(e).__name__}); give a folder you can write to."
        ) from None
    os.close(handle)
    os.unlink(probe)


def refuse_to_replace(paths: Sequence[str | os.PathLike], overwrite: bool, flag: str = "--out") -> None:
    """Refuse, before any work, to replace one of ``paths`` unless ``overwrite`` (a :class:`CommandError`)."""
    existing = [str(p) for p in map(pathlib.Path, paths) if p.exists()]
    if not existing or overwrite:
        return
    one = len(existing) == 1
    listing = repr(existing[0]) if one else f"{existing[0]!r} and {len(existing) - 1} more of its outputs"
    raise CommandError(
        f"{listing} already exist{'s' if one else ''}; pass --overwrite to replace {'it' if one else 'them'}, or "
        f"give another {flag}."
    )


def add_overwrite_option(parser: argparse.ArgumentParser, what: str) -> None:
    """The ``--overwrite`` flag (:func:`refuse_to_replace`); ``what`` it replaces goes in the help."""
    parser.add_argument("--overwrite", action="store_true", help=f"replace {what}")


def write_through_partial(obj: Any, out: pathlib.Path, partial: pathlib.Path | None = None) -> None:
    """``obj.save`` to ``out`` through a temporary file (default ``out`` + ``.partial``): never half a file."""
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(out.name + ".partial") if partial is None else partial
    try:
        obj.save(partial)
        os.replace(partial, out)
    except BaseException:
        if partial.is_file():
            partial.unlink()
        raise


def add_decoder_out(parser: argparse.ArgumentParser, default: str) -> None:
    """The ``--out`` decoder file and ``--overwrite`` of a command that saves an intent decoder."""
    parser.add_argument(
        "--out",
        type=output_file,
        default=default,
        help="file the decoder is saved to (a safe decoder file: JSON and safetensors in a zip; the name is kept as "
        "given)",
    )
    add_overwrite_option(parser, "an existing --out file")


def checked_out_file(args: argparse.Namespace) -> pathlib.Path:
    """``--out`` as a path, refused (before any work) when it exists without ``--overwrite`` or cannot be written."""
    out = pathlib.Path(args.out)
    refuse_to_replace([out], args.overwrite)
    check_writable(out, folder=False)
    return out
