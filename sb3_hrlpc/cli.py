"""The ``hrlpc`` command line: ``demo``, ``train``, ``train-decoder``, ``evaluate``, ``tune``, ``play``.

Run ``hrlpc <command> --help`` for each command's options. Layout: one ``cmd_<name>`` function per command, the
argument types and :func:`build_parser` (every option of every command, declared in one place), and :func:`main`,
which turns a mistake in the arguments, a file that cannot be used or Ctrl-C into one line on stderr and an exit
code (2: bad arguments or files, 1: a run that failed, 130: interrupted) instead of a traceback.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import re
import sys
import time
import warnings
from collections.abc import Sequence
from typing import Any

from sb3_hrlpc.version import __version__

#: Folder under which the commands write by default.
DEFAULT_OUT = "hrlpc_runs"
#: File name of the model that ``hrlpc train`` writes in ``--out``.
MODEL_FILE = "hrlpc_model.zip"
#: HRLPC's options for loose members that ``hrlpc train`` and ``hrlpc demo`` use (``--paper-rule`` turns them off;
#: the measurements behind them: docs/results.md).
LOOSE_MEMBER_OPTIONS = dict(min_explore_share=0.5, bootstrap="supported", conservative_weight=1.0)
#: Exit code of a run stopped by Ctrl-C (128 + SIGINT, as shells report it).
EXIT_INTERRUPTED = 130
#: The arbitration settings of the shipped copilot, chosen on the knowledge pilots
#: (``experiments/results/arbitration_options.md``): the Q-range floor ``m`` and the cost budget's ``lambda``. The demo
#: shows them beside the paper's rule (``m = 0``, no budget).
SHIPPED_MIN_Q_RANGE = 8.0
SHIPPED_COST_MEMORY = 0.5
#: The shipped copilot's trust, chosen on tuning pilots of four designs
#: (``experiments/results/trust_remembering_budget.md``): after a failed episode the member flies (beta_c = 1) and
#: the pilot is honoured only where its action is the best; its decoder remembers each pilot's kind.
SHIPPED_TRUST = {
    "beta": 1.0,
    "min_q_range": 0.0,
    "patience": None,
    "cost_memory": None,
    "relax_budget": False,
    "probation": None,
}

KEYS_HELP = """\
keys (in the game window):
  UP       main engine (action 2)
  LEFT     left orientation engine: pushes the lander left (action 1)
  RIGHT    right orientation engine: pushes the lander right (action 3)
  (none)   engines off (action 0)
  ESC      quit (closing the window does the same)
When several arrow keys are held, the one pressed last wins. With a copilot, the status line shows your key, the
action applied and who is in control."""


class CommandError(Exception):
    """A mistake in what was asked (a bad option, a file that cannot be used): shown as one line, no traceback.

    :param message: what was wrong and what to do
    :param code: the exit code (2 for bad arguments or files, :data:`EXIT_INTERRUPTED` for Ctrl-C)
    """

    def __init__(self, message: str, code: int = 2) -> None:
        super().__init__(message)
        self.code = code


# ---------------------------------------------------------------------------- helpers
def _console() -> Any:
    from rich.console import Console

    # Long paths stay on one line (soft_wrap), so they can be copied. In a terminal (or with COLUMNS set) rich uses
    # its width; when the output is not a terminal (a log, CI) a wide page keeps the tables readable.
    width = None if sys.stdout.isatty() or os.environ.get("COLUMNS") else 160
    return Console(soft_wrap=True, width=width)


def _frame_table(frame: Any, title: str, headers: dict[str, str] | None = None, formats: dict | None = None) -> Any:
    """A rich table of ``frame`` that never cuts a text cell (pilot names): text columns keep their full width.

    :param frame: the DataFrame
    :param title: the table's title
    :param headers: column -> header (columns not named keep their name); ``None``: every column as it is
    :param formats: column -> format spec of its numbers (default ``.3f`` for floats)
    """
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


def _print_results(console: Any, results: Any, title: str) -> None:
    """The evaluation table (one row per pilot and mode) and the per-mode summary, both fitted to the console."""
    console.print(_frame_table(results.to_frame(), title, EVALUATION_COLUMNS, _NUMBER_FORMATS))
    console.print(_frame_table(results.summary_frame(), "Over pilots, per mode", SUMMARY_COLUMNS, _NUMBER_FORMATS))
    console.print(
        "fidelity: share of steps on which the pilot's own action was executed (agent alone: its agreement with "
        "the pilot)"
    )


def _make_training_env(seed: int, feedback: bool = True, n_envs: int = 1) -> Any:
    import gymnasium as gym
    from stable_baselines3.common.env_util import make_vec_env

    import sb3_hrlpc  # noqa: F401  (registers the env)
    from sb3_hrlpc.envs import HumanFeedback

    def make() -> gym.Env:
        env = gym.make("sb3_hrlpc/LunarLanderTarget-v0")
        return HumanFeedback(env) if feedback else env

    return make_vec_env(make, n_envs=n_envs, seed=seed)


def _constraints(kind: str) -> list:
    from sb3_hrlpc.constraints import Unconstrained, graded_constraint_family, pilot_constraint_family
    from sb3_hrlpc.pilots import pilot_population

    if kind == "graded":
        return graded_constraint_family(pilot_population()[:5])
    if kind == "family":
        return pilot_constraint_family(pilot_population())
    if kind == "singles":
        return pilot_constraint_family(pilot_population(), unions=[])
    return [Unconstrained(4)]


def _first_line(error: BaseException) -> str:
    text = error.args[0] if isinstance(error, KeyError) and error.args else error  # KeyError's str() adds quotes
    lines = str(text).strip().splitlines()
    return lines[0] if lines else type(error).__name__


def _load_decoder(spec: str) -> Any:
    """``bayes``, ``gain-tolerant``, ``adaptive``, ``prior`` or the path of a saved decoder (``IntentDecoder.save``)."""
    from sb3_hrlpc.shared_control.intent import (
        AdaptiveIntentDecoder,
        IntentDecoder,
        PriorMeanDecoder,
        default_intent_decoder,
        gain_tolerant_intent_decoder,
    )

    if spec == "bayes":
        return default_intent_decoder()
    if spec == "gain-tolerant":
        return gain_tolerant_intent_decoder()
    if spec == "adaptive":
        return AdaptiveIntentDecoder()
    if spec == "prior":
        return PriorMeanDecoder()
    path = pathlib.Path(spec)
    choices = (
        "give 'bayes', 'gain-tolerant', 'adaptive', 'prior' or a decoder file written by `hrlpc train-decoder`, "
        "`hrlpc calibrate` or `hrlpc play --save-decoder` (.pt)"
    )
    if path.is_dir():
        raise CommandError(f"--decoder {spec!r} is a folder; {choices}.")
    if not path.exists():
        raise CommandError(f"--decoder {spec!r}: no such file; {choices}.")
    try:
        return IntentDecoder.load(path)
    except Exception as e:  # torch's unpickler, a dict that is no decoder, ...: all mean "not a decoder file"
        raise CommandError(f"--decoder {spec!r} is not a saved intent decoder ({_first_line(e)}); {choices}.") from None


def _member(text: str | None) -> int | str | None:
    """A member name, or its index when ``text`` is a number."""
    return int(text) if text is not None and text.isdigit() else text


def _model_path(text: str) -> pathlib.Path:
    path = pathlib.Path(text)
    if path.is_dir():
        inside = path / MODEL_FILE
        hint = f" (did you mean {str(inside)!r}?)" if inside.exists() else ""
        raise CommandError(
            f"--model {text!r} is a folder{hint}; give an HRLPC model (.zip, from hrlpc train) or a copilot file "
            "(SharedControlPolicy.save)."
        )
    if not path.exists() and not pathlib.Path(f"{text}.zip").exists():
        raise CommandError(f"--model {text!r}: no such file; give an HRLPC model (.zip) or a copilot file.")
    return path


def _load_saved_copilot(path: pathlib.Path | None) -> Any:
    """A copilot file (``None``: the copilot shipped with the package), as one-line errors."""
    from sb3_hrlpc import SharedControlPolicy

    if path is None:
        try:
            return SharedControlPolicy.pretrained()
        except (FileNotFoundError, ValueError) as e:
            raise CommandError(f"no --model given and {_first_line(e)}") from None
    try:
        return SharedControlPolicy.load(path)
    except Exception as e:  # a truncated or foreign file fails in whichever library reads it first
        reason = _first_line(e)
        if re.search(r"<_io\.\w+ object at 0x[0-9a-f]+>", reason):  # the agent stored inside the file is damaged
            raise CommandError(
                f"--model {str(path)!r} is damaged: the HRLPC model stored inside this copilot file cannot be read. "
                "Save the copilot again (SharedControlPolicy.save), or use another copy."
            ) from None
        raise CommandError(f"--model {str(path)!r}: {reason}") from None


#: ``--cost-memory`` not given (``None`` is a value of its own: no budget).
_UNSET = object()


def _load_copilot(args: argparse.Namespace) -> Any:
    """The copilot named by ``--model`` (none: the shipped copilot), with ``--alpha``, ``--beta``, ``--decoder``,
    ``--remember-pilots`` and ``--member`` applied.

    A copilot file (:meth:`SharedControlPolicy.save`) keeps its saved values for the options not given; an HRLPC
    model (``.zip`` from ``hrlpc train``) gets alpha 0.6, beta 0.3, the Bayesian decoder and its best member unless
    told otherwise.
    """
    from sb3_hrlpc import HRLPC, SharedControlPolicy
    from sb3_hrlpc.shared_control.copilot_file import is_copilot_file
    from sb3_hrlpc.shared_control.intent import default_intent_decoder, remembering_pilots

    path = None if args.model is None else _model_path(args.model)
    alpha, beta = getattr(args, "alpha", None), getattr(args, "beta", None)
    floor = getattr(args, "min_q_range", None)
    override = getattr(args, "override_action", None)
    memory = getattr(args, "cost_memory", _UNSET)
    member = _member(args.member)
    intent = _load_decoder(args.decoder) if args.decoder is not None else None
    remember = bool(getattr(args, "remember_pilots", False))
    if path is None or path.suffix == ".pkl" or (path.exists() and is_copilot_file(path)):
        saved = _load_saved_copilot(path)
        model, similarity, rule = saved.model, saved.similarity, saved.rule
        alpha = saved.alpha if alpha is None else alpha
        beta = saved.beta if beta is None else beta
        floor = saved.min_q_range if floor is None else floor
        override = saved.override_action if override is None else override
        memory = saved.cost_memory if memory is _UNSET else memory
        trust = _trust(args, saved.trust)
        trust = saved.trust if trust is _UNSET else trust
        member = saved.member if member is None else member
        intent = saved.intent if intent is None else intent
    else:
        try:
            model = HRLPC.load(path)
        except (ValueError, OSError) as e:  # a missing, damaged or foreign file: check_model_file says which
            raise CommandError(f"--model {args.model!r}: {_first_line(e)}") from None
        similarity, rule = None, "hrlpc"
        alpha = 0.6 if alpha is None else alpha
        beta = 0.3 if beta is None else beta
        floor = 0.0 if floor is None else floor
        override = "best" if override is None else override
        memory = None if memory is _UNSET else memory
        trust = _trust(args)
        trust = None if trust is _UNSET else trust
    if remember:
        try:
            intent = remembering_pilots(default_intent_decoder() if intent is None else intent)
        except TypeError:
            raise CommandError(
                "--remember-pilots needs a Bayesian decoder (--decoder bayes or gain-tolerant), got "
                f"{type(intent).__name__}."
            ) from None
    try:
        return SharedControlPolicy(
            model,
            alpha=alpha,
            beta=beta,
            intent=intent,
            similarity=similarity,
            member=member,
            rule=rule,
            min_q_range=floor,
            override_action=override,
            cost_memory=memory,
            trust=trust,
        )
    except (ValueError, KeyError, IndexError, TypeError) as e:  # an unknown member name or index
        raise CommandError(f"--member {args.member!r}: {_first_line(e)}") from None


#: The destinations of the options that build the copilot (``copilot_options`` in :func:`build_parser`).
COPILOT_OPTION_DESTS = (
    *("model", "alpha", "beta", "min_q_range", "override_action", "cost_memory", "decoder", "member"),
    *("trust", "trust_patience", "trust_probation", "trust_cost_memory", "trust_relax_budget", "remember_pilots"),
)


def _copilot_options_given(args: argparse.Namespace) -> list[str]:
    """The copilot options (``--model``, ``--alpha``, ``--decoder``, ``--trust``, ...) given on the command line:
    those whose value is not the command's default (``--trust none`` is given; ``--alpha 0`` too)."""
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    command = sub.choices[args.command]
    given = [name for name in COPILOT_OPTION_DESTS if getattr(args, name, None) is not command.get_default(name)]
    return ["--" + name.replace("_", "-") for name in given]


def _trust(args: argparse.Namespace, saved: Any = None) -> Any:
    """The ``OutcomeTrust`` of ``--trust`` and its ``--trust-*`` options; ``None`` for ``--trust none``; ``_UNSET`` when
    neither is given (the copilot's own). Without ``--trust``, the ``--trust-*`` options change ``saved``, the
    trust saved in the copilot file."""
    from sb3_hrlpc.shared_control import OutcomeTrust

    beta = getattr(args, "trust", _UNSET)
    relax = getattr(args, "trust_relax_budget", None)  # True, False (--no-trust-relax-budget) or not given
    given = {
        "--trust-patience": ("patience", getattr(args, "trust_patience", _UNSET)),  # None: 'never'
        "--trust-cost-memory": ("cost_memory", getattr(args, "trust_cost_memory", _UNSET)),  # None: 'none'
        "--trust-relax-budget": ("relax_budget", _UNSET if relax is None else bool(relax)),
        "--trust-probation": ("probation", getattr(args, "trust_probation", _UNSET)),  # None: 'never'
    }
    extras = {flag: setting for flag, setting in given.items() if setting[1] is not _UNSET}
    if beta is _UNSET and not extras:
        return _UNSET  # the copilot's own
    if beta is None or (beta is _UNSET and saved is None):
        if extras:
            where = "--trust none turns the trust off" if beta is None else "this copilot has no trust of its own"
            raise CommandError(
                f"{' and '.join(extras)} {'sets an option' if len(extras) == 1 else 'set options'} of the trust, but "
                f"{where}; give --trust BETA_C too, or drop {'it' if len(extras) == 1 else 'them'}."
            )
        return beta
    settings = saved.to_dict() if beta is _UNSET else {"beta": beta, "min_q_range": 0.0}
    settings.update(dict(extras.values()))
    return OutcomeTrust(**settings)


def _interrupted_checkpoint(model: Any, out: pathlib.Path) -> pathlib.Path:
    """Save a partly trained model under a name that says so, beside (never over) the finished model."""
    path = out / f"hrlpc_model.interrupted_at_{model.num_timesteps}_steps.zip"
    model.save(path)
    return path


# ---------------------------------------------------------------------------- commands
def cmd_train(args: argparse.Namespace) -> int:
    """Train HRLPC; the model is written to ``--out``/hrlpc_model.zip only when training finishes."""
    from sb3_hrlpc import HRLPC

    console = _console()
    out = pathlib.Path(args.out)
    final = out / MODEL_FILE
    if final.exists() and not args.overwrite:
        raise CommandError(
            f"{str(final)!r} already exists; pass --overwrite to replace it, or give another --out folder."
        )
    constraints = _constraints(args.constraints)
    if args.constraints_from:  # the person's own flights: their top-1 and top-2 actions, beside the others
        from sb3_hrlpc.constraints.demonstration import demonstration_constraints

        try:
            constraints += demonstration_constraints(args.constraints_from, seed=args.seed)
        except (FileNotFoundError, ValueError) as e:
            raise CommandError(f"--constraints-from: {_first_line(e)}") from None
    out.mkdir(parents=True, exist_ok=True)  # after the checks: a refused command leaves nothing behind
    env = _make_training_env(args.seed, feedback=not args.no_feedback, n_envs=args.n_envs)
    model = HRLPC(
        "MlpPolicy",
        env,
        constraints=constraints,
        learning_starts=args.learning_starts,
        tensorboard_log=str(out / "tensorboard"),
        seed=args.seed,
        verbose=args.verbose,
        **(LOOSE_MEMBER_OPTIONS if args.loose_member_options else {}),
    )
    console.print(f"Training HRLPC with {len(model.members)} members for {args.timesteps} steps ...")
    untouched = f" ({str(final)!r} is untouched)" if final.exists() else ""
    try:
        model.learn(args.timesteps, progress_bar=args.progress_bar, tb_log_name="hrlpc")
    except KeyboardInterrupt:
        checkpoint = _interrupted_checkpoint(model, out)
        raise CommandError(
            f"interrupted after {model.num_timesteps} of {args.timesteps} steps; the partly trained model is kept as "
            f"{str(checkpoint)!r}{untouched}.",
            code=EXIT_INTERRUPTED,
        ) from None
    except Exception:
        checkpoint = _interrupted_checkpoint(model, out)
        print(
            f"hrlpc train: training failed; the partly trained model is kept as {str(checkpoint)!r}.", file=sys.stderr
        )
        raise
    partial = out / "hrlpc_model.partial.zip"  # written whole, then renamed: a crash while saving loses nothing
    model.save(partial)
    os.replace(partial, final)
    console.print(f"Model saved to {final}")
    print(model.members_table())
    return 0


def cmd_train_decoder(args: argparse.Namespace) -> int:
    """Train the LSTM intent decoder; written to ``--out`` only when training finishes."""
    from sb3_hrlpc.pilots import pilot_population
    from sb3_hrlpc.shared_control.intent import train_lstm_decoder

    out = pathlib.Path(args.out)
    if out.exists() and not args.overwrite:
        raise CommandError(f"{args.out!r} already exists; pass --overwrite to replace it, or give another --out.")
    try:
        decoder, history = train_lstm_decoder(
            pilot_population(), n_episodes=args.episodes, seed=args.seed, epochs=args.epochs, progress_bar=True
        )
    except ValueError as e:  # too few episodes to hold some out
        raise CommandError(f"--episodes {args.episodes}: {_first_line(e)}") from None
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(out.name + ".partial")
    decoder.save(partial)
    os.replace(partial, out)
    _console().print(
        f"LSTM intent decoder saved to {out}: held-out target error {history.initial_held_out_error:.3f} "
        f"untrained -> {history.final_held_out_error:.3f} after {args.epochs} epochs"
    )
    return 0


def cmd_calibrate(args: argparse.Namespace) -> int:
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
    out = pathlib.Path(args.out)
    if out.exists() and not args.overwrite:
        raise CommandError(f"{args.out!r} already exists; pass --overwrite to replace it, or give another --out.")
    console = _console()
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
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(out.name + ".partial")
    decoder.save(partial)
    os.replace(partial, out)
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


def cmd_evaluate(args: argparse.Namespace) -> int:
    """Volunteers alone, the agent alone and shared control: tables, CSV and box plots."""
    from sb3_hrlpc.pilots import volunteer_population
    from sb3_hrlpc.shared_control.evaluation import evaluate_shared_control

    console = _console()
    copilot = _load_copilot(args)
    results = evaluate_shared_control(copilot, volunteer_population(), args.episodes, seed=args.seed, progress_bar=True)
    out = pathlib.Path(args.out)
    _print_results(console, results, f"{copilot}, {args.episodes} episodes per pilot and mode")
    csv_path, plot_path = results.to_csv(out / "shared_control.csv"), results.plot(out / "shared_control.png")
    console.print(f"CSV: {csv_path}   plot: {plot_path}")
    return 0


def cmd_tune(args: argparse.Namespace) -> int:
    """Tune alpha and beta with Optuna (one score, or the win-rate / fidelity trade-off with ``--trade-off``)."""
    import optuna

    from sb3_hrlpc.pilots import volunteer_population
    from sb3_hrlpc.tuning import (
        FlatStudyWarning,
        all_trials_score_the_same,
        pareto_front,
        pick_trade_off,
        plot_pareto_front,
        trial_counts,
        tune_copilot,
    )

    optuna.logging.set_verbosity(optuna.logging.WARNING)  # the progress bar shows the best trial so far
    console = _console()
    out = pathlib.Path(args.out)
    if args.max_crash_rate is not None and not args.trade_off:
        raise CommandError("--max-crash-rate applies to the trade-off study: add --trade-off, or leave it out.")
    if args.grace_period is not None and args.grace_period <= args.heartbeat_interval:
        raise CommandError(
            f"--grace-period ({args.grace_period} s) must be longer than --heartbeat-interval "
            f"({args.heartbeat_interval} s), or a live trial would count as dead; leave it out for twice the interval."
        )
    if args.study_name is not None and not args.study_name.strip():
        raise CommandError("--study-name is empty; give a name, or leave it out for the default.")
    copilot = _load_copilot(args)
    if (args.rule or copilot.rule) != "hrlpc" and copilot.trust is not None:
        raise CommandError(
            f"--rule {args.rule or copilot.rule}: this copilot learns whom to trust ({copilot.trust!r}), and its trust "
            "needs the 'hrlpc' rule; tune with --rule hrlpc, or add --trust none to tune the copilot without it."
        )
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)  # after every check: a refused command leaves nothing behind
    options: dict[str, Any] = {
        "storage": args.storage,
        "folder": out,
        "n_episodes": args.episodes,
        "seed": args.seed,
        "sampler_seed": args.sampler_seed,
        "n_jobs": args.n_jobs,
        "total_trials": args.total_trials,
        "rule": args.rule or copilot.rule,
        "heartbeat_interval": args.heartbeat_interval,
        "grace_period": args.grace_period,
        "progress_bar": True,
    }
    if args.study_name is not None:
        options["study_name"] = args.study_name
    if args.trade_off:
        options.update(max_crash_rate=args.max_crash_rate, win_tolerance=args.win_tolerance)
    else:
        options.update(crash_weight=args.crash_weight, pruner=args.pruner)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FlatStudyWarning)  # said below, in words that fit the command
            study, tuned = tune_copilot(
                copilot, volunteer_population(), args.trials, trade_off=args.trade_off, **options
            )
    except ValueError as e:  # a storage that cannot be opened, a worker whose set-up differs from the study's, ...
        if created and not any(out.iterdir()):
            out.rmdir()
        raise CommandError(str(e), code=1) from None
    frame = study.trials_dataframe(attrs=("number", "values" if args.trade_off else "value", "params", "user_attrs"))
    frame["state"] = [t.state.name for t in study.get_trials(deepcopy=False)]
    trials_csv = out / "trials.csv"
    frame.to_csv(trials_csv, index=False)
    counts = trial_counts(study)
    console.print(
        f"Study {study.study_name!r}, trials: "
        + ", ".join(f"{n} {'failed' if state == 'fail' else state}" for state, n in counts.items() if n)
    )
    if all_trials_score_the_same(study):
        console.print(
            f"Every one of the {counts['complete']} completed trials scored the same: alpha and beta make no "
            "difference to this copilot with these pilots and episodes, so no setting is better than another and "
            f"none is saved as tuned (the copilot keeps alpha = {copilot.alpha:.3f}, beta = {copilot.beta:.3f}). "
            "Try more --episodes, or check that the copilot's member ever disagrees with the pilots."
        )
        console.print(f"trials: {trials_csv}")
        return 0
    if args.trade_off:
        front = pareto_front(study)
        front.to_csv(out / "pareto_front.csv", index=False)
        plot = plot_pareto_front(study, out / "pareto_front.png", win_tolerance=args.win_tolerance)
        picked = pick_trade_off(study, win_tolerance=args.win_tolerance)
        console.print(_frame_table(front, f"Pareto front ({len(front)} trials)"))
        console.print(
            f"Picked trial {picked.number} (the highest fidelity within {args.win_tolerance} of the best win rate): "
            f"alpha = {tuned.alpha:.3f}, beta = {tuned.beta:.3f}, win rate {picked.user_attrs['win_rate']:.3f}, "
            f"fidelity {picked.user_attrs['fidelity']:.3f}, crash rate {picked.user_attrs['crash_rate']:.3f}"
        )
        console.print(f"Pareto front: {out / 'pareto_front.csv'}   plot: {plot}")
    else:
        best = study.best_trial
        console.print(
            f"Best trial {best.number}: alpha = {tuned.alpha:.3f}, beta = {tuned.beta:.3f}, score = {best.value:.3f} "
            f"(win rate {best.user_attrs['win_rate']:.3f}, crash rate {best.user_attrs['crash_rate']:.3f}, "
            f"fidelity {best.user_attrs.get('fidelity', float('nan')):.3f})"
        )
    path = out / "copilot_tuned.zip"
    tuned.save(path)
    console.print(f"tuned copilot: {path}   trials: {trials_csv}   (check it: hrlpc evaluate --model {path})")
    return 0


def cmd_play(args: argparse.Namespace) -> int:
    """Fly the lander with the arrow keys, with the copilot or alone."""
    from sb3_hrlpc.pilots.keyboard import NoDisplayError
    from sb3_hrlpc.shared_control.play import play

    if args.episodes == 0:
        written = f"; nothing written to {args.record}" if args.record else ""
        print(f"hrlpc play: --episodes 0, so no flight is flown{written}.")
        return 0
    if args.solo:
        ignored = _copilot_options_given(args)
        if ignored:
            them = "it" if len(ignored) == 1 else "them"
            options = ", ".join(ignored)
            raise CommandError(f"--solo flies without the copilot, so {options} would do nothing: drop {them}.")
    if args.record:  # before any flight is flown, so that none is lost
        from sb3_hrlpc.demonstrations import check_flight_file

        try:
            check_flight_file(args.record)
        except ValueError as e:
            raise CommandError(f"--record: {e}") from None
    copilot = None if args.solo else _load_copilot(args)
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


def cmd_demo(args: argparse.Namespace) -> int:
    """The whole method on a fresh install: pilots, HRLPC training, shared control with volunteers."""
    import numpy as np
    import pandas as pd

    from sb3_hrlpc import HRLPC, SharedControlPolicy
    from sb3_hrlpc.constraints import graded_constraint_family
    from sb3_hrlpc.envs import LunarLanderTarget
    from sb3_hrlpc.pilots import pilot_population, run_episode, volunteer_population
    from sb3_hrlpc.shared_control.evaluation import evaluate_shared_control
    from sb3_hrlpc.shared_control.intent import default_intent_decoder

    console = _console()
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    started = time.time()

    console.rule("1. The world and the pilots whose knowledge builds the constraints")
    env = LunarLanderTarget()
    rows = []
    for pilot in pilot_population():
        results = [run_episode(pilot, env, seed=args.seed + i) for i in range(args.pilot_episodes)]
        outcomes = np.array([r.outcome for r in results])
        rows.append(
            {
                "pilot": pilot.name,
                "success": float((outcomes == "landed").mean()),
                "crash": float((outcomes == "crashed").mean()),
                "mean_steps": float(np.mean([r.steps for r in results])),
            }
        )
    pilots_frame = pd.DataFrame(rows)
    pilots_frame.to_csv(out / "pilots.csv", index=False)
    console.print(_frame_table(pilots_frame, f"Pilots alone, {args.pilot_episodes} episodes each"))

    console.rule("2. HRLPC training: one masked QR-DQN member per constraint, UCB exploration, elimination")
    constraints = graded_constraint_family(pilot_population()[:5])
    model = HRLPC(
        "MlpPolicy",
        _make_training_env(args.seed),
        constraints=constraints,
        tensorboard_log=str(out / "tensorboard"),
        seed=args.seed,
        **LOOSE_MEMBER_OPTIONS,
    )
    console.print(
        f"{len(constraints)} members, from loose to tight (graded_constraint_family of the first five pilots); "
        f"options for loose members: {LOOSE_MEMBER_OPTIONS}"
    )
    model.learn(args.timesteps, progress_bar=True, tb_log_name="demo")
    model_path = out / MODEL_FILE
    model.save(model_path)
    console.print("What each member allows ('allowed': mean number of allowed actions on replay states):")
    print(model.members_table())

    console.rule("3. Shared control with the 12 simulated volunteers")
    copilot = SharedControlPolicy(model, alpha=args.alpha, beta=args.beta, intent=default_intent_decoder())
    copilot_path = out / "copilot.zip"
    copilot.save(copilot_path)
    results = evaluate_shared_control(
        copilot, volunteer_population(), args.episodes, seed=args.seed + 10_000, progress_bar=True
    )
    _print_results(
        console, results, f"Volunteers alone, the agent alone and shared control ({args.episodes} episodes each)"
    )
    summary = results.to_frame().groupby("mode", sort=False)[["win_rate", "crash_rate", "fidelity"]].mean()
    console.print(_frame_table(summary.reset_index(), "Mean over volunteers"))
    csv_path = results.to_csv(out / "shared_control.csv")
    plot_path = results.plot(out / "shared_control.png")

    console.rule("4. The trade-off the thresholds make: win rate against fidelity")
    trade_off = []
    settings = [(a, b, 0.0, None) for a, b in sorted({(0.0, 0.0), (args.alpha, args.beta), (0.9, 0.8), (1.0, 1.0)})]
    # the shipped copilot's settings: keep control where it is cheap (the floor), but not cheap mistakes that repeat
    settings.append((args.alpha, args.beta, SHIPPED_MIN_Q_RANGE, SHIPPED_COST_MEMORY))
    for alpha, beta, floor, memory in settings:
        policy = SharedControlPolicy(
            model, alpha=alpha, beta=beta, intent=default_intent_decoder(), min_q_range=floor, cost_memory=memory
        )
        shared = evaluate_shared_control(
            policy, volunteer_population(), args.episodes, seed=args.seed + 10_000, modes=("shared",)
        ).to_frame()
        trade_off.append(
            {
                "alpha": alpha,
                "beta": beta,
                "min_q_range": floor,
                "cost_memory": "none" if memory is None else memory,
                "win_rate": shared["win_rate"].mean(),
                "crash_rate": shared["crash_rate"].mean(),
                "fidelity": shared["fidelity"].mean(),
            }
        )
    trade_off_frame = pd.DataFrame(trade_off)
    trade_off_path = out / "trade_off.csv"
    trade_off_frame.to_csv(trade_off_path, index=False)
    console.print(
        _frame_table(
            trade_off_frame,
            "Mean over volunteers: higher alpha and beta follow the human less often (lower fidelity) and override "
            "more of their mistakes; a Q-range floor (min_q_range, return units) keeps the human's action where "
            "every action is about as good, and a cost budget (cost_memory) overrides cheap mistakes that repeat",
        )
    )
    try:  # the copilot shipped with the package: the same method, trained far longer than this demo's model
        shipped = SharedControlPolicy.pretrained()
    except FileNotFoundError:
        shipped = None
    if shipped is not None:
        frame = evaluate_shared_control(
            shipped, volunteer_population(), args.episodes, seed=args.seed + 10_000, modes=("shared",)
        ).to_frame()
        row = frame[["win_rate", "crash_rate", "fidelity"]].mean().to_frame().T
        console.print(
            _frame_table(
                row,
                f"The shipped copilot (SharedControlPolicy.pretrained(): 80k training steps, alpha {shipped.alpha}, "
                f"beta {shipped.beta}, Q-range floor {shipped.min_q_range:g}, cost budget {shipped.cost_memory}; it "
                "learns from each volunteer's outcomes whom to trust and which kind of pilot flies), same "
                "volunteers and episodes",
            )
        )

    console.rule("Where things went")
    console.print(f"pilot table:       {out / 'pilots.csv'}")
    console.print(f"HRLPC model:       {model_path}")
    console.print(f"copilot (policy):  {copilot_path}   (fly it yourself: hrlpc play --model {copilot_path})")
    console.print(f"TensorBoard logs:  {out / 'tensorboard'}   (tensorboard --logdir {out / 'tensorboard'})")
    console.print(f"results CSV:       {csv_path}")
    console.print(f"box plots:         {plot_path}")
    console.print(f"trade-off table:   {trade_off_path}")
    console.print(f"done in {time.time() - started:.0f} s")
    return 0


# ---------------------------------------------------------------------------- argument types
def positive_int(text: str) -> int:
    """An integer >= 1 (argparse type)."""
    value = _int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 1, got {text}")
    return value


def non_negative_int(text: str) -> int:
    """An integer >= 0 (argparse type)."""
    value = _int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 0, got {text}")
    return value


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


def positive_float(text: str) -> float:
    """A finite number > 0 (argparse type)."""
    value = non_negative_float(text)
    if value == 0.0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def _int(text: str) -> int:
    try:
        return int(text.replace("_", ""))
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None


def _file_in_the_way(path: pathlib.Path) -> pathlib.Path | None:
    """The nearest existing folder above ``path``, when it is in fact a file (nothing can be made below it)."""
    for parent in path.absolute().parents:
        if parent.exists():
            return None if parent.is_dir() else parent
    return None


def output_folder(text: str) -> str:
    """A folder a command writes in, checked before any work starts: not a file, and not below one (argparse
    type; a missing folder is created when the command writes)."""
    path = pathlib.Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a file; give a folder (it is created if missing)")
    blocking = _file_in_the_way(path)
    if blocking is not None:
        raise argparse.ArgumentTypeError(f"{text!r} cannot be made: {str(blocking)!r} is a file, not a folder")
    return text


def output_file(text: str) -> str:
    """A file a command writes, checked before any work starts: not a folder, and not below a file (argparse
    type; missing folders above it are created when the command writes)."""
    path = pathlib.Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a folder; give a file's path")
    blocking = _file_in_the_way(path)
    if blocking is not None:
        raise argparse.ArgumentTypeError(f"{text!r} cannot be written: {str(blocking)!r} is a file, not a folder")
    return text


# ---------------------------------------------------------------------------- parser
class _HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the layout of descriptions and epilogs, and adds ``(default: ...)`` to every option that has one."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "default" in text or action.default in (None, argparse.SUPPRESS) or not action.option_strings:
            return text
        if isinstance(action, argparse._StoreTrueAction):  # a flag: off unless given
            return text
        return f"{text} (default: %(default)s)"


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line: ``hrlpc train: error: ... (see hrlpc train --help)``."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """Every command and option of ``hrlpc``, in one place."""
    threads = _Parser(add_help=False)  # --threads is accepted before and after the command
    threads.add_argument("--threads", type=positive_int, default=argparse.SUPPRESS, help="torch threads (default: 1)")
    parser = _Parser(
        prog="hrlpc",
        description="Human-in-the-loop RL with policy constraints (HRLPC) for shared autonomy.",
        formatter_class=_HelpFormatter,
    )
    parser.add_argument("--threads", type=positive_int, default=1, help="torch threads (default: 1)")
    parser.add_argument("--version", action="version", version=f"hrlpc (sb3_hrlpc) {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="command")

    def command(name: str, help_text: str, func: Any, epilog: str | None = None) -> argparse.ArgumentParser:
        p = sub.add_parser(
            name,
            help=help_text,
            description=help_text,
            epilog=epilog,
            parents=[threads],
            formatter_class=_HelpFormatter,
        )
        p.set_defaults(func=func)
        return p

    def copilot_options(p: argparse.ArgumentParser, required: bool, thresholds: bool = True) -> None:
        """The options that build the copilot: its model, decoder and member, the arbitration's options and trust,
        and with ``thresholds`` alpha and beta (``hrlpc tune`` searches those itself)."""
        p.add_argument(
            "--model",
            required=required,
            help="an HRLPC model (.zip, from hrlpc train) or a copilot file (SharedControlPolicy.save)"
            + ("" if required else "; default: the copilot shipped with the package"),
        )
        if thresholds:
            p.add_argument(
                "--alpha",
                type=fraction,
                help="alpha in [0, 1], the tolerance for suboptimal human "
                "actions (default: the copilot's saved value, 0.6 for a .zip)",
            )
            p.add_argument(
                "--beta",
                type=fraction,
                help="beta in [0, 1], the tolerance for dangerous human actions "
                "(default: the copilot's saved value, 0.3 for a .zip)",
            )
        # the arbitration's options and the trust: every command that builds a copilot
        p.add_argument(
            "--min-q-range",
            type=non_negative_float,
            help="the arbitration's Q-range floor m in return units: a human action costing at most "
            "(1 - beta) m is kept (default: the copilot's saved value, 0 = the paper's rule for a .zip)",
        )
        p.add_argument(
            "--override-action",
            choices=["best", "member"],
            help="what is executed when the human is overridden: best (the paper's a*) or member (the assisting "
            "member's own greedy action over its constraint) (default: the copilot's saved value, best for a .zip)",
        )
        p.add_argument(
            "--cost-memory",
            type=cost_memory,
            default=_UNSET,
            metavar="LAMBDA",
            help="the cost budget's memory in [0, 1): the floor shrinks while the executed actions' costs add up; "
            "'none' keeps it fixed (default: the copilot's saved value, none for a .zip)",
        )
        p.add_argument(
            "--trust",
            type=trust_beta,
            default=_UNSET,
            metavar="BETA_C",
            help="learn whom to trust: after an episode that does not land on the target, fly that pilot "
            "cautiously, with beta BETA_C and the member's own action on overrides; 'none': never (default: the "
            "copilot's saved value, none for a .zip; experiments/results/trust.md)",
        )
        p.add_argument(
            "--trust-patience",
            type=patience,
            default=_UNSET,
            metavar="EPISODES",
            help="landings in a row after which the cautious copilot trusts the pilot again; 'never': it stays "
            "cautious (default: the copilot's saved trust's, never for a new --trust)",
        )
        p.add_argument(
            "--trust-probation",
            type=patience,
            default=_UNSET,
            metavar="EPISODES",
            help="after this many cautious episodes fly a trusted trial; a landed trial trusts the pilot again, a "
            "failed one doubles the wait; 'never': no trials (default: the copilot's saved trust's, never for a new "
            "--trust)",
        )
        p.add_argument(
            "--trust-cost-memory",
            type=cost_memory,
            default=_UNSET,
            metavar="LAMBDA",
            help="a cost budget of this memory while cautious; 'none': no budget (default: the copilot's saved "
            "trust's, none for a new --trust)",
        )
        p.add_argument(
            "--remember-pilots",
            action="store_true",
            help="the Bayesian decoder learns from each episode's outcome which kind of pilot flies and starts "
            "the next episode from it (docs/results.md, the closed loop)",
        )
        p.add_argument(
            "--trust-relax-budget",
            action=argparse.BooleanOptionalAction,
            default=None,
            help="fly a pilot whose last episode landed without the copilot's cost budget (a pilot not yet seen "
            "landing keeps it); --no-trust-relax-budget: keep it for all (default: the copilot's saved trust's, off "
            "for a new --trust)",
        )
        p.add_argument(
            "--decoder",
            help="intent decoder: bayes; gain-tolerant (bayes plus 150 random gain variants of the expert, for pilots "
            "tuned otherwise); adaptive (bayes, then a model of each pilot learned from their landings on "
            "the pad: AdaptiveIntentDecoder); prior; or a file from hrlpc train-decoder, hrlpc calibrate or hrlpc play "
            "--save-decoder (default: the copilot's saved decoder, bayes for a .zip)",
        )
        p.add_argument(
            "--member",
            help="the HRLPC member that assists, by name or index (default: the copilot's saved member, the best "
            "member for a .zip)",
        )

    demo = command("demo", "the whole method end to end, with a table of results", cmd_demo)
    demo.add_argument("--timesteps", type=positive_int, default=20_000, help="HRLPC training steps")
    demo.add_argument("--episodes", type=positive_int, default=10, help="evaluation episodes per volunteer and mode")
    demo.add_argument("--pilot-episodes", type=positive_int, default=20, help="episodes per pilot in the pilot table")
    demo.add_argument(
        "--alpha", type=fraction, default=0.6, help="alpha in [0, 1], the tolerance for suboptimal human actions"
    )
    demo.add_argument(
        "--beta", type=fraction, default=0.3, help="beta in [0, 1], the tolerance for dangerous human actions"
    )
    demo.add_argument("--seed", type=int, default=0, help="seed of training and of the evaluation episodes")
    demo.add_argument(
        "--out", type=output_folder, default=f"{DEFAULT_OUT}/demo", help="folder for logs, models, CSV and plots"
    )

    train = command(
        "train",
        "train HRLPC on LunarLanderTarget with the pilots' constraints",
        cmd_train,
        epilog=f"The model is written to OUT/{MODEL_FILE} when training ends, through a temporary file, so a crash\n"
        "never leaves half a model. An existing model is never replaced unless --overwrite is given. A run stopped\n"
        "by Ctrl-C or an error keeps its partly trained model as OUT/hrlpc_model.interrupted_at_<N>_steps.zip.",
    )
    train.add_argument("--timesteps", type=positive_int, default=200_000, help="training steps")
    train.add_argument(
        "--constraints",
        choices=["graded", "family", "singles", "unconstrained"],
        default="graded",
        help="members' constraints: graded (each of the first five pilots' acceptable actions, their unions, the "
        "safety rules and unconstrained), family (the paper's: each pilot's top-1 action and unions), singles (one "
        "per pilot) or one unconstrained member",
    )
    train.add_argument(
        "--paper-rule",
        dest="loose_member_options",
        action="store_false",
        help="train with the paper's rule alone: no exploration floor, bootstrap over each member's constraint, no "
        f"conservative term (default: {', '.join(f'{k}={v}' for k, v in LOOSE_MEMBER_OPTIONS.items())})",
    )
    train.add_argument("--n-envs", type=positive_int, default=1, help="environments stepped together")
    train.add_argument(
        "--learning-starts", type=non_negative_int, default=1000, help="steps of warm-up before gradient updates"
    )
    train.add_argument(
        "--constraints-from",
        nargs="+",
        metavar="FLIGHTS",
        help="flight files (hrlpc play --record): add members whose constraints are learned from them (the "
        "person's top-1 and top-2 actions), beside the others (default: none)",
    )
    train.add_argument("--no-feedback", action="store_true", help="train on R_task alone (no HumanFeedback)")
    train.add_argument("--seed", type=int, default=0, help="seed of the model and the environments")
    train.add_argument("--verbose", type=int, choices=[0, 1, 2], default=1, help="SB3 verbosity")
    train.add_argument("--progress-bar", action="store_true", help="show a progress bar")
    train.add_argument(
        "--out", type=output_folder, default=f"{DEFAULT_OUT}/train", help="folder for the model and TensorBoard logs"
    )
    train.add_argument("--overwrite", action="store_true", help=f"replace an existing OUT/{MODEL_FILE}")

    decoder = command("train-decoder", "train the LSTM intent decoder on pilot rollouts", cmd_train_decoder)
    decoder.add_argument("--episodes", type=positive_int, default=300, help="pilot episodes to train on")
    decoder.add_argument("--epochs", type=positive_int, default=20, help="training epochs")
    decoder.add_argument("--seed", type=int, default=0, help="seed of the episodes and the network")
    decoder.add_argument(
        "--out", type=output_file, default=f"{DEFAULT_OUT}/lstm_decoder.pt", help="file the decoder is saved to"
    )
    decoder.add_argument("--overwrite", action="store_true", help="replace an existing --out file")

    calibrate = command(
        "calibrate",
        "calibrate an intent decoder to one pilot (a person's recorded flights, or a simulated pilot)",
        cmd_calibrate,
        epilog="A person first flies alone with the pad shown and records it:\n"
        "  hrlpc play --solo --episodes 30 --record me.jsonl\n"
        "  hrlpc calibrate --flights me.jsonl --out me_decoder.pt\n"
        "  hrlpc play --decoder me_decoder.pt\n"
        "30 episodes measured well (docs/results.md); with fewer than about 20 the default decoder is better for the\n"
        "project's own pilots.",
    )
    who = calibrate.add_mutually_exclusive_group(required=True)
    who.add_argument(
        "--flights",
        nargs="+",
        metavar="FILE",
        help="flight files recorded by hrlpc play --record (this or --pilot; no default)",
    )
    who.add_argument(
        "--pilot",
        help="a simulated pilot by name (e.g. volunteer_11_late_noisy) that flies --episodes (this or --flights; no "
        "default)",
    )
    calibrate.add_argument("--episodes", type=positive_int, default=30, help="calibration episodes of --pilot")
    calibrate.add_argument("--epochs", type=positive_int, default=40, help="passes over the calibration steps")
    calibrate.add_argument("--max-steps", type=positive_int, default=300, help="steps of each episode used")
    calibrate.add_argument("--seed", type=int, default=0, help="seed of the calibration episodes and of the fit")
    calibrate.add_argument(
        "--lags",
        type=positive_int,
        nargs="+",
        default=(),
        metavar="STEPS",
        help="also give the pilot model the states these many steps before (a reaction delay; 50 steps per second; "
        "default: none)",
    )
    calibrate.add_argument(
        "--population-weight",
        type=float,
        default=0.5,
        metavar="W",
        help="prior probability in [0, 1) that the pilot is one of the default decoder's pilot models rather than "
        "the calibrated one; 0: the calibrated model alone (default: 0.5)",
    )
    calibrate.add_argument(
        "--check-episodes",
        type=non_negative_int,
        default=10,
        help="with --pilot: other episodes on which the default and the calibrated decoder are compared; 0 for none "
        "(default: %(default)s)",
    )
    calibrate.add_argument("--check-seed", type=int, default=100_000, help="seed of the first check episode")
    calibrate.add_argument(
        "--out", type=output_file, default=f"{DEFAULT_OUT}/calibrated_decoder.pt", help="file the decoder is saved to"
    )
    calibrate.add_argument("--overwrite", action="store_true", help="replace an existing --out file")

    evaluate = command("evaluate", "evaluate shared control with the 12 simulated volunteers", cmd_evaluate)
    copilot_options(evaluate, required=False)
    evaluate.add_argument("--episodes", type=positive_int, default=20, help="episodes per volunteer and mode")
    evaluate.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    evaluate.add_argument(
        "--out", type=output_folder, default=f"{DEFAULT_OUT}/evaluate", help="folder for the CSV and the plot"
    )

    tune = command(
        "tune",
        "tune the arbitration thresholds alpha and beta with Optuna",
        cmd_tune,
        epilog="Watch a study live: optuna-dashboard sqlite:///OUT/hrlpc_tuning.db (see docs/tuning.md).",
    )
    copilot_options(tune, required=True, thresholds=False)
    tune.add_argument("--trials", type=positive_int, default=50, help="trials this process runs")
    tune.add_argument("--episodes", type=positive_int, default=10, help="episodes per volunteer and trial")
    tune.add_argument(
        "--storage",
        help="Optuna storage: a .log journal file, sqlite:///file.db or postgresql+psycopg2://user@host:port/db "
        "(default: hrlpc_tuning.db in --out)",
    )
    tune.add_argument(
        "--study-name",
        help="workers with the same study name and storage share trials (default: hrlpc_alpha_beta, "
        "hrlpc_trade_off with --trade-off)",
    )
    tune.add_argument("--seed", type=int, default=0, help="seed of the evaluation episodes (the same for all workers)")
    tune.add_argument(
        "--sampler-seed",
        type=int,
        help="sampler seed, one per worker (default: --seed + the trials in the study: a rerun draws new points)",
    )
    tune.add_argument("--n-jobs", type=positive_int, default=1, help="trials run in parallel threads of this process")
    tune.add_argument(
        "--total-trials", type=positive_int, help="stop when the study has this many finished trials (default: none)"
    )
    tune.add_argument(
        "--crash-weight", type=non_negative_float, default=1.0, help="W in score = win rate - W * crash rate"
    )
    tune.add_argument("--rule", choices=["hrlpc", "reddy"], help="arbitration rule (default: the copilot's)")
    tune.add_argument("--pruner", choices=["median", "halving", "none"], default="median", help="Optuna pruner")
    tune.add_argument(
        "--trade-off",
        action="store_true",
        help="tune win rate and fidelity together (two objectives), plot the Pareto front and pick the highest "
        "fidelity within --win-tolerance of the best win rate",
    )
    tune.add_argument(
        "--max-crash-rate",
        type=fraction,
        help="with --trade-off: a trial crashing more often is infeasible (default: none, the crash rate is a "
        "third objective, minimised)",
    )
    tune.add_argument(
        "--win-tolerance", type=fraction, default=0.05, help="with --trade-off: win rate given up for fidelity"
    )
    tune.add_argument(
        "--heartbeat-interval",
        type=positive_int,
        default=60,
        help="seconds between a running trial's heartbeats in a database storage; a trial whose worker died is "
        "marked failed and retried",
    )
    tune.add_argument(
        "--grace-period",
        type=positive_int,
        help="seconds without a heartbeat before a trial counts as dead (default: twice --heartbeat-interval)",
    )
    tune.add_argument(
        "--out",
        type=output_folder,
        default=f"{DEFAULT_OUT}/tune",
        help="folder for the study database, trials.csv, copilot",
    )

    play = command(
        "play", "fly the lander yourself with the arrow keys, with the copilot or alone", cmd_play, epilog=KEYS_HELP
    )
    copilot_options(play, required=False)
    play.add_argument("--solo", action="store_true", help="fly alone, without the copilot")
    play.add_argument("--episodes", type=non_negative_int, default=3, help="episodes to fly")
    play.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    play.add_argument("--max-steps", type=positive_int, help="end an episode after this many steps (default: none)")
    play.add_argument(
        "--log", type=output_file, default=f"{DEFAULT_OUT}/play_log.csv", help="CSV log the episodes are appended to"
    )
    play.add_argument(
        "--record",
        type=output_file,
        metavar="FILE",
        help="append each flight (observations, your actions, target, outcome) to FILE, JSON lines "
        "(sb3_hrlpc.demonstrations); train on them with hrlpc train --constraints-from FILE",
    )
    play.add_argument(
        "--save-decoder",
        type=output_file,
        metavar="FILE",
        help="with --decoder adaptive: save the decoder learned from your landings on the pad to FILE at the end "
        "(it needs 10 landings), to fly with later: --decoder FILE",
    )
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


if __name__ == "__main__":
    sys.exit(main())
