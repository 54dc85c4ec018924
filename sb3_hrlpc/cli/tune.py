"""``hrlpc tune``: tune the arbitration thresholds alpha and beta with Optuna."""

from __future__ import annotations

import argparse
import pathlib
import warnings
from typing import Any

from sb3_hrlpc.cli.common import (
    DEFAULT_OUT,
    EXIT_INTERRUPTED,
    CommandError,
    add_command,
    add_overwrite_option,
    check_writable,
    fraction,
    frame_table,
    make_console,
    non_negative_float,
    output_folder,
    positive_int,
    random_seed,
    refuse_to_replace,
)
from sb3_hrlpc.cli.copilot import add_copilot_options, load_copilot


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Add ``hrlpc tune`` and its options to the subparsers ``sub``."""
    p = add_command(
        sub,
        "tune",
        "tune the arbitration thresholds alpha and beta with Optuna",
        run,
        epilog="Watch a study live: optuna-dashboard sqlite:///OUT/hrlpc_tuning.db (see docs/tuning.md).",
    )
    add_copilot_options(p, required=True, thresholds=False)
    p.add_argument("--trials", type=positive_int, default=50, help="trials this process runs")
    p.add_argument("--episodes", type=positive_int, default=10, help="episodes per volunteer and trial")
    p.add_argument(
        "--storage",
        help="Optuna storage: a .log journal file, sqlite:///file.db or postgresql+psycopg2://user@host:port/db "
        "(default: hrlpc_tuning.db in --out)",
    )
    p.add_argument(
        "--study-name",
        help="workers with the same study name and storage share trials (default: hrlpc_alpha_beta, "
        "hrlpc_trade_off with --trade-off)",
    )
    p.add_argument("--seed", type=random_seed, default=0, help="seed of the evaluation episodes (same for all workers)")
    p.add_argument(
        "--sampler-seed",
        type=random_seed,
        help="sampler seed, one per worker (default: --seed + the trials in the study: a rerun draws new points)",
    )
    p.add_argument("--n-jobs", type=positive_int, default=1, help="trials run in parallel threads of this process")
    p.add_argument("--total-trials", type=positive_int, help="stop at this many finished trials (default: none)")
    p.add_argument(
        "--crash-weight", type=non_negative_float, default=1.0, help="W in score = win rate - W * crash rate"
    )
    p.add_argument("--rule", choices=["hrlpc", "reddy"], help="arbitration rule (default: the copilot's)")
    p.add_argument("--pruner", choices=["median", "halving", "none"], default="median", help="Optuna pruner")
    p.add_argument(
        "--trade-off",
        action="store_true",
        help="tune win rate and fidelity together (two objectives), plot the Pareto front and pick the highest "
        "fidelity within --win-tolerance of the best win rate",
    )
    p.add_argument(
        "--max-crash-rate",
        type=fraction,
        help="with --trade-off: a trial crashing more often is infeasible (default: none, the crash rate is a "
        "third objective, minimised)",
    )
    p.add_argument(
        "--win-tolerance", type=fraction, default=0.05, help="with --trade-off: win rate given up for fidelity"
    )
    p.add_argument(
        "--heartbeat-interval",
        type=positive_int,
        default=60,
        help="seconds between a running trial's heartbeats in a database storage (a dead worker's trial is retried)",
    )
    p.add_argument(
        "--grace-period",
        type=positive_int,
        help="seconds without a heartbeat before a trial counts as dead (default: twice --heartbeat-interval)",
    )
    p.add_argument("--out", type=output_folder, default=f"{DEFAULT_OUT}/tune", help="folder for the study and results")
    add_overwrite_option(
        p, "an earlier run's trials.csv, copilot_tuned.zip and Pareto front in OUT (the study itself is continued)"
    )
    return p


#: What ``hrlpc tune`` writes in ``--out`` beside the study's database, which a rerun continues.
OUTPUTS = ("trials.csv", "copilot_tuned.zip", "pareto_front.csv", "pareto_front.png")


def write_trials(study: Any, out: pathlib.Path, win_tolerance: float) -> pathlib.Path:
    """Write every trial of ``study`` (:func:`~sb3_hrlpc.tuning.trials_frame`) to ``out``/trials.csv."""
    from sb3_hrlpc.tuning import trials_frame

    trials_csv = out / "trials.csv"
    trials_frame(study, win_tolerance=win_tolerance).to_csv(trials_csv, index=False)
    return trials_csv


def interrupted_report(interrupt: Any, out: pathlib.Path, win_tolerance: float) -> str:
    """Write what an interrupted study finished (trials.csv, the tuned copilot) and say where, in one line."""
    from sb3_hrlpc.tuning import trial_counts

    study = interrupt.study
    if not study.get_trials(deepcopy=False):
        return "interrupted (Ctrl-C) before any trial finished; nothing written."
    trials_csv = write_trials(study, out, win_tolerance)
    counts = trial_counts(study)
    written = f"trials in {str(trials_csv)!r}"
    if interrupt.tuned is not None:
        path = interrupt.tuned.save(out / "copilot_tuned.zip")
        written += f", the best of them as {str(path)!r}"
    elif counts["complete"] == 0:
        written += " (no trial completed, so no tuned copilot)"
    else:
        written += " (every completed trial scored the same, so no tuned copilot)"
    return f"interrupted (Ctrl-C) after {counts['complete']} completed trials; kept the {written}."


def run(args: argparse.Namespace) -> int:
    """Tune alpha and beta with Optuna (one score, or the win-rate / fidelity trade-off with ``--trade-off``)."""
    import optuna

    from sb3_hrlpc.pilots import volunteer_population
    from sb3_hrlpc.tuning import (
        FlatStudyWarning,
        NoiseWarning,
        StudySettings,
        TrialSettings,
        TuningInterrupted,
        all_trials_score_the_same,
        best_trial,
        compare_with_baseline,
        pareto_front,
        pick_trade_off,
        plot_pareto_front,
        trial_counts,
        tune_copilot,
    )

    optuna.logging.set_verbosity(optuna.logging.WARNING)  # the progress bar shows the best trial so far
    console = make_console()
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
    copilot = load_copilot(args)
    if (args.rule or copilot.rule) != "hrlpc" and copilot.trust is not None:
        raise CommandError(
            f"--rule {args.rule or copilot.rule}: this copilot learns whom to trust ({copilot.trust!r}), and its trust "
            "needs the 'hrlpc' rule; tune with --rule hrlpc, or add --trust none to tune the copilot without it."
        )
    refuse_to_replace([out / name for name in OUTPUTS], args.overwrite, "--out folder")
    check_writable(out)
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)  # after every check: a refused command leaves nothing behind
    study_settings = StudySettings(
        name=args.study_name,
        storage=args.storage,
        folder=out,
        pruner=args.pruner,
        sampler_seed=args.sampler_seed,
        n_jobs=args.n_jobs,
        total_trials=args.total_trials,
        heartbeat_interval=args.heartbeat_interval,
        grace_period=args.grace_period,
        progress_bar=True,
    )
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FlatStudyWarning)  # said below, in words that fit the command
            warnings.simplefilter("ignore", NoiseWarning)  # likewise
            study, tuned = tune_copilot(
                copilot,
                volunteer_population(),
                args.trials,
                trade_off=args.trade_off,
                rule=args.rule,
                crash_weight=args.crash_weight,
                max_crash_rate=args.max_crash_rate,
                win_tolerance=args.win_tolerance,
                trials=TrialSettings(n_episodes=args.episodes, seed=args.seed),
                study=study_settings,
            )
    except ValueError as e:  # a storage that cannot be opened, a worker whose set-up differs from the study's, ...
        if created and not any(out.iterdir()):
            out.rmdir()
        raise CommandError(str(e), code=1) from None
    except TuningInterrupted as interrupt:  # Ctrl-C: keep what finished
        raise CommandError(interrupted_report(interrupt, out, args.win_tolerance), code=EXIT_INTERRUPTED) from None
    trials_csv = write_trials(study, out, args.win_tolerance)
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
        console.print(frame_table(front, f"Pareto front ({len(front)} trials)"))
        console.print(
            f"Picked trial {picked.number} (the highest fidelity within {args.win_tolerance} of the best win rate): "
            f"alpha = {tuned.alpha:.3f}, beta = {tuned.beta:.3f}, win rate {picked.user_attrs['win_rate']:.3f}, "
            f"fidelity {picked.user_attrs['fidelity']:.3f}, crash rate {picked.user_attrs['crash_rate']:.3f}"
        )
        console.print(f"Pareto front: {out / 'pareto_front.csv'}   plot: {plot}")
    else:
        best = best_trial(study)
        console.print(f"Best trial {best.number}: {_setting(best)}, score = {best.value:.3f} ({_rates(best)})")
        comparison = compare_with_baseline(study)
        own = f"the copilot keeps alpha = {copilot.alpha:.3f}, beta = {copilot.beta:.3f}"
        if comparison is None:
            console.print(
                "No baseline trial (at the copilot's own alpha and beta) has completed in this study yet, so the best "
                "trial is not compared with the copilot's own setting."
            )
        elif comparison.best_is_baseline:
            console.print(
                f"No trial scored better than the copilot's own setting (the baseline, trial {best.number}): {own} "
                "and none is saved as tuned."
            )
            console.print(f"trials: {trials_csv}")
            return 0
        elif not comparison.distinguishable:
            base = comparison.baseline
            console.print(f"Baseline trial {base.number}: {_setting(base)}, score = {base.value:.3f} ({_rates(base)})")
            more = f" Try --episodes {comparison.episodes_needed}." if comparison.practical else ""
            console.print(f"{comparison.message()} None is saved as tuned ({own}).{more}")
            console.print(f"trials: {trials_csv}")
            return 0
        else:
            console.print(
                f"Better than the copilot's own setting (baseline trial {comparison.baseline.number}, score "
                f"{comparison.baseline.value:.3f}) by {comparison.difference:+.3f}, beyond noise "
                f"({'paired ' if comparison.paired else ''}standard error {comparison.standard_error:.3f})."
            )
    path = out / "copilot_tuned.zip"
    tuned.save(path)
    console.print(f"tuned copilot: {path}   trials: {trials_csv}   (check it: hrlpc evaluate --model {path})")
    return 0


def _setting(trial: Any) -> str:
    """A trial's alpha, beta (and floor) as text."""
    text = f"alpha = {trial.params['alpha']:.3f}, beta = {trial.params.get('beta', 0.0):.3f}"
    if "min_q_range" in trial.params:
        text += f", min_q_range = {trial.params['min_q_range']:.3f}"
    return text


def _rates(trial: Any) -> str:
    """A trial's win rate with its 95% interval, crash rate and fidelity as text."""
    attrs = trial.user_attrs
    interval = ""
    if "win_rate_ci_low" in attrs:
        low, high = attrs["win_rate_ci_low"], attrs["win_rate_ci_high"]
        interval = f" [95%: {low:.3f} to {high:.3f}, {attrs['n_episodes']} episodes]"
    return (
        f"win rate {attrs['win_rate']:.3f}{interval}, crash rate {attrs['crash_rate']:.3f}, "
        f"fidelity {attrs.get('fidelity', float('nan')):.3f}"
    )
