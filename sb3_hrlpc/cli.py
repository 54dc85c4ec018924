"""The ``hrlpc`` command line: ``demo``, ``train``, ``train-decoder``, ``evaluate``, ``tune``, ``play``.

Run ``hrlpc <command> --help`` for each command's options.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time
from collections.abc import Sequence
from typing import Any

DEFAULT_OUT = "hrlpc_runs"


# ---------------------------------------------------------------------------- helpers
def _console() -> Any:
    from rich.console import Console

    # Long paths stay on one line (soft_wrap), so they can be copied; when the output is not a terminal (a log, CI),
    # a wide page keeps tables with long pilot names readable instead of rich's 80 columns.
    return Console(soft_wrap=True, width=None if sys.stdout.isatty() else 160)


def _frame_table(frame: Any, title: str) -> Any:
    from rich.table import Table

    table = Table(title=title)
    for column in frame.columns:
        text = frame[column].dtype == object
        table.add_column(str(column), justify="left" if text else "right", no_wrap=text)
    for row in frame.itertuples(index=False):
        table.add_row(*[f"{v:.3f}" if isinstance(v, float) else str(v) for v in row])
    return table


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
    from sb3_hrlpc.constraints import Unconstrained, pilot_constraint_family
    from sb3_hrlpc.pilots import pilot_population

    if kind == "family":
        return pilot_constraint_family(pilot_population())
    if kind == "singles":
        return pilot_constraint_family(pilot_population(), unions=[])
    if kind == "unconstrained":
        return [Unconstrained(4)]
    raise SystemExit(f"Unknown --constraints {kind!r}: choose family, singles or unconstrained.")


def _load_decoder(spec: str) -> Any:
    from sb3_hrlpc.shared_control.intent import IntentDecoder, PriorMeanDecoder, default_intent_decoder

    if spec == "bayes":
        return default_intent_decoder()
    if spec == "prior":
        return PriorMeanDecoder()
    path = pathlib.Path(spec)
    if not path.exists():
        raise SystemExit(f"--decoder {spec!r}: expected 'bayes', 'prior' or the path of a saved decoder (.pt).")
    return IntentDecoder.load(path)


def _load_copilot(path: str | None, alpha: float | None, beta: float | None, decoder: str, member: str | None) -> Any:
    from sb3_hrlpc import SharedControlPolicy
    from sb3_hrlpc.shared_control.copilot_file import is_copilot_file

    overrides = {k: v for k, v in (("alpha", alpha), ("beta", beta)) if v is not None}
    from sb3_hrlpc import HRLPC

    try:
        if path is None:  # no --model: the copilot shipped with the package
            return SharedControlPolicy.pretrained(**overrides)
        if is_copilot_file(path) or path.endswith(".pkl"):
            return SharedControlPolicy.load(path, **overrides)
        model = HRLPC.load(path)
    except (ValueError, FileNotFoundError) as e:  # a missing, damaged or foreign file: say so without a traceback
        raise SystemExit(f"--model {path!r}: {e}" if path else f"no --model given: {e}") from None
    return SharedControlPolicy(
        model,
        alpha=overrides.get("alpha", 0.6),
        beta=overrides.get("beta", 0.3),
        intent=_load_decoder(decoder),
        member=member,
    )


# ---------------------------------------------------------------------------- commands
def cmd_train(args: argparse.Namespace) -> int:
    from sb3_hrlpc import HRLPC

    console = _console()
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env = _make_training_env(args.seed, feedback=not args.no_feedback, n_envs=args.n_envs)
    constraints = _constraints(args.constraints)
    if args.constraints_from:  # the person's own flights: their top-1 and top-2 actions, beside the others
        from sb3_hrlpc.constraints.demonstration import demonstration_constraints

        try:
            constraints += demonstration_constraints(args.constraints_from, seed=args.seed)
        except (FileNotFoundError, ValueError) as e:
            raise SystemExit(f"--constraints-from: {e}") from None
    model = HRLPC(
        "MlpPolicy",
        env,
        constraints=constraints,
        learning_starts=args.learning_starts,
        tensorboard_log=str(out / "tensorboard"),
        seed=args.seed,
        verbose=args.verbose,
    )
    console.print(f"Training HRLPC with {len(model.members)} members for {args.timesteps} steps ...")
    try:
        model.learn(args.timesteps, progress_bar=args.progress_bar, tb_log_name="hrlpc")
    finally:
        path = out / "hrlpc_model.zip"
        model.save(path)
        console.print(f"Model saved to {path}")
    print(model.members_table())
    return 0


def cmd_train_decoder(args: argparse.Namespace) -> int:
    from sb3_hrlpc.pilots import pilot_population
    from sb3_hrlpc.shared_control.intent import train_lstm_decoder

    decoder, history = train_lstm_decoder(
        pilot_population(), n_episodes=args.episodes, seed=args.seed, epochs=args.epochs, progress_bar=True
    )
    pathlib.Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    decoder.save(args.out)
    _console().print(
        f"LSTM intent decoder saved to {args.out}: held-out target error {history.initial_held_out_error:.3f} "
        f"untrained -> {history.final_held_out_error:.3f} after {args.epochs} epochs"
    )
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    from sb3_hrlpc.pilots import volunteer_population
    from sb3_hrlpc.shared_control.evaluation import evaluate_shared_control

    console = _console()
    copilot = _load_copilot(args.model, args.alpha, args.beta, args.decoder, args.member)
    results = evaluate_shared_control(copilot, volunteer_population(), args.episodes, seed=args.seed, progress_bar=True)
    out = pathlib.Path(args.out)
    console.print(_frame_table(results.to_frame().drop(columns=["win_low", "win_high"]), f"{copilot}"))
    console.print(results.summary())
    csv_path, plot_path = results.to_csv(out / "shared_control.csv"), results.plot(out / "shared_control.png")
    console.print(f"CSV: {csv_path}   plot: {plot_path}")
    return 0


def cmd_tune(args: argparse.Namespace) -> int:
    import optuna

    from sb3_hrlpc.pilots import volunteer_population
    from sb3_hrlpc.tuning import tune_copilot

    optuna.logging.set_verbosity(optuna.logging.WARNING)  # the progress bar shows the best trial so far
    console = _console()
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    copilot = _load_copilot(args.model, None, None, args.decoder, args.member)
    try:
        study, tuned = tune_copilot(
            copilot,
            volunteer_population(),
            args.trials,
            study_name=args.study_name,
            storage=args.storage,
            folder=out,
            n_episodes=args.episodes,
            seed=args.seed,
            sampler_seed=args.sampler_seed,
            n_jobs=args.n_jobs,
            total_trials=args.total_trials,
            crash_weight=args.crash_weight,
            rule=args.rule or copilot.rule,
            pruner=args.pruner,
            progress_bar=True,
        )
    except ValueError as e:  # a storage that cannot be opened, a worker whose set-up differs from the study's, ...
        raise SystemExit(f"hrlpc tune: {e}") from None
    frame = study.trials_dataframe(attrs=("number", "value", "params", "user_attrs", "state"))
    trials_csv = out / "trials.csv"
    frame.to_csv(trials_csv, index=False)
    best = study.best_trial
    console.print(
        f"Best of {len(frame)} trials in study {study.study_name!r} (trial {best.number}): "
        f"alpha = {tuned.alpha:.3f}, beta = {tuned.beta:.3f}, score = {best.value:.3f} "
        f"(win rate {best.user_attrs['win_rate']:.3f}, crash rate {best.user_attrs['crash_rate']:.3f})"
    )
    path = out / "copilot_tuned.pkl"
    tuned.save(path)
    console.print(f"tuned copilot: {path}   trials: {trials_csv}   (check it: hrlpc evaluate --model {path})")
    return 0


def cmd_play(args: argparse.Namespace) -> int:
    from sb3_hrlpc.shared_control.play import play

    if args.episodes == 0:
        written = f"; nothing written to {args.record}" if args.record else ""
        print(f"hrlpc play: --episodes 0, so no flight is flown{written}.")
        return 0
    copilot = None if args.solo else _load_copilot(args.model, args.alpha, args.beta, args.decoder, None)
    from sb3_hrlpc.pilots.keyboard import NoDisplayError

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
        raise SystemExit(f"hrlpc play: {e}") from None
    for row in rows:
        print(f"episode {row['episode']}: {row['outcome']} in {row['steps']} steps, return {row['return']}")
    print(f"Episodes appended to {args.log}")
    if args.record:
        print(f"Flights appended to {args.record} (learn from them: hrlpc train --constraints-from {args.record})")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    """The whole method on a fresh install: pilots, HRLPC training, shared control with volunteers."""
    import numpy as np
    import pandas as pd

    from sb3_hrlpc import HRLPC, SharedControlPolicy
    from sb3_hrlpc.constraints import pilot_constraint_family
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
    constraints = pilot_constraint_family(pilot_population())
    model = HRLPC(
        "MlpPolicy",
        _make_training_env(args.seed),
        constraints=constraints,
        tensorboard_log=str(out / "tensorboard"),
        seed=args.seed,
    )
    console.print(f"{len(constraints)} members: {', '.join(c.name for c in constraints)}")
    model.learn(args.timesteps, progress_bar=True, tb_log_name="demo")
    model_path = out / "hrlpc_model.zip"
    model.save(model_path)
    print(model.members_table())

    console.rule("3. Shared control with the 12 simulated volunteers")
    copilot = SharedControlPolicy(model, alpha=args.alpha, beta=args.beta, intent=default_intent_decoder())
    copilot_path = out / "copilot.pkl"
    copilot.save(copilot_path)
    results = evaluate_shared_control(
        copilot, volunteer_population(), args.episodes, seed=args.seed + 10_000, progress_bar=True
    )
    frame = results.to_frame()
    console.print(
        _frame_table(
            frame[["pilot", "mode", "win_rate", "crash_rate", "timeout_rate", "mean_steps", "override_rate"]],
            f"Volunteers alone, the agent alone and shared control ({args.episodes} episodes each)",
        )
    )
    summary = frame.groupby("mode", sort=False)[["win_rate", "crash_rate"]].mean()
    console.print(_frame_table(summary.reset_index(), "Mean over volunteers"))
    csv_path = results.to_csv(out / "shared_control.csv")
    plot_path = results.plot(out / "shared_control.png")

    console.rule("Where things went")
    console.print(f"pilot table:       {out / 'pilots.csv'}")
    console.print(f"HRLPC model:       {model_path}")
    console.print(f"copilot (policy):  {copilot_path}   (fly it yourself: hrlpc play --model {copilot_path})")
    console.print(f"TensorBoard logs:  {out / 'tensorboard'}   (tensorboard --logdir {out / 'tensorboard'})")
    console.print(f"results CSV:       {csv_path}")
    console.print(f"box plots:         {plot_path}")
    console.print(f"done in {time.time() - started:.0f} s")
    return 0


# ---------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hrlpc", description="Human-in-the-loop RL with policy constraints (HRLPC) for shared autonomy."
    )
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="the whole method end to end, with a table of results")
    demo.add_argument("--timesteps", type=int, default=20_000, help="HRLPC training steps (default 20000)")
    demo.add_argument("--episodes", type=int, default=10, help="evaluation episodes per volunteer and mode")
    demo.add_argument("--pilot-episodes", type=int, default=20, help="episodes per pilot in the pilot table")
    demo.add_argument("--alpha", type=float, default=0.6, help="alpha: tolerance for suboptimal human actions")
    demo.add_argument("--beta", type=float, default=0.3, help="beta: tolerance for dangerous human actions")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--out", default=f"{DEFAULT_OUT}/demo", help="folder for logs, models, CSV and plots")
    demo.set_defaults(func=cmd_demo)

    train = sub.add_parser("train", help="train HRLPC on LunarLanderTarget with the pilots' constraints")
    train.add_argument("--timesteps", type=int, default=200_000)
    train.add_argument("--constraints", default="family", help="family (default), singles or unconstrained")
    train.add_argument(
        "--constraints-from",
        nargs="+",
        default=None,
        metavar="FLIGHTS",
        help="flight files (hrlpc play --record): add the constraints learned from them (top-1 and top-2 actions)",
    )
    train.add_argument("--n-envs", type=int, default=1)
    train.add_argument("--learning-starts", type=int, default=1000)
    train.add_argument("--no-feedback", action="store_true", help="train on R_task alone (no HumanFeedback)")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--verbose", type=int, default=1)
    train.add_argument("--progress-bar", action="store_true")
    train.add_argument("--out", default=f"{DEFAULT_OUT}/train")
    train.set_defaults(func=cmd_train)

    decoder = sub.add_parser("train-decoder", help="train the LSTM intent decoder on pilot rollouts")
    decoder.add_argument("--episodes", type=int, default=300)
    decoder.add_argument("--epochs", type=int, default=20)
    decoder.add_argument("--seed", type=int, default=0)
    decoder.add_argument("--out", default=f"{DEFAULT_OUT}/lstm_decoder.pt")
    decoder.set_defaults(func=cmd_train_decoder)

    tune = sub.add_parser("tune", help="tune the arbitration thresholds alpha and beta with Optuna")
    tune.add_argument("--model", required=True, help="an HRLPC .zip or a SharedControlPolicy .pkl (copilot)")
    tune.add_argument("--trials", type=int, default=50, help="trials this process runs (default 50)")
    tune.add_argument("--episodes", type=int, default=10, help="episodes per volunteer and trial (default 10)")
    tune.add_argument(
        "--storage",
        default=None,
        help="Optuna storage: a .log journal file, sqlite:///file.db or postgresql://user@host:port/db "
        "(default: hrlpc_tuning.db in --out)",
    )
    tune.add_argument(
        "--study-name", default="hrlpc_alpha_beta", help="workers with the same study name and storage share trials"
    )
    tune.add_argument("--seed", type=int, default=0, help="seed of the evaluation episodes (the same for all workers)")
    tune.add_argument("--sampler-seed", type=int, default=None, help="sampler seed (default --seed); one per worker")
    tune.add_argument("--n-jobs", type=int, default=1, help="trials run in parallel threads of this process")
    tune.add_argument("--total-trials", type=int, default=None, help="stop when the study has this many trials")
    tune.add_argument("--crash-weight", type=float, default=1.0, help="score = win rate - W * crash rate (W=1)")
    tune.add_argument("--rule", choices=["hrlpc", "reddy"], default=None, help="default: the copilot's, else hrlpc")
    tune.add_argument("--pruner", choices=["median", "halving", "none"], default="median")
    tune.add_argument("--decoder", default="bayes", help="bayes, prior or a saved decoder path (HRLPC .zip only)")
    tune.add_argument("--member", default=None, help="which HRLPC member assists (default: the best; .zip only)")
    tune.add_argument("--out", default=f"{DEFAULT_OUT}/tune", help="folder for the study database, trials.csv, copilot")
    tune.set_defaults(func=cmd_tune)

    commands = (("evaluate", "evaluate shared control with the 12 volunteers"), ("play", "fly it yourself"))
    from sb3_hrlpc.pilots.keyboard import KEY_HELP

    keys = "keys:\n" + "\n".join(f"  {key:<8} {effect}" for key, effect in KEY_HELP)
    for name, help_text in commands:
        extra = {"epilog": keys, "formatter_class": argparse.RawDescriptionHelpFormatter} if name == "play" else {}
        p = sub.add_parser(name, help=help_text, **extra)
        p.add_argument("--model", default=None, help="a copilot file or an HRLPC .zip (default: the shipped copilot)")
        p.add_argument("--alpha", type=float, default=None, help="alpha (default: saved value, else 0.6)")
        p.add_argument("--beta", type=float, default=None, help="beta (default: saved value, else 0.3)")
        p.add_argument("--decoder", default="bayes", help="bayes, prior or a saved decoder path (HRLPC .zip only)")
        p.add_argument("--seed", type=int, default=0)
        if name == "evaluate":
            p.add_argument("--member", default=None, help="which HRLPC member assists (default: the best)")
            p.add_argument("--episodes", type=int, default=20)
            p.add_argument("--out", default=f"{DEFAULT_OUT}/evaluate")
            p.set_defaults(func=cmd_evaluate)
        else:
            p.add_argument("--solo", action="store_true", help="fly alone, without the copilot")
            p.add_argument("--episodes", type=int, default=3)
            p.add_argument("--max-steps", type=int, default=None)
            p.add_argument("--log", default=f"{DEFAULT_OUT}/play_log.csv", help="CSV log the episodes are appended to")
            p.add_argument("--record", default=None, metavar="FILE", help="append each flight to FILE (JSON lines)")
            p.set_defaults(func=cmd_play)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    import torch

    # One thread: small networks and batched envs run faster without intra-op threading on few cores.
    torch.set_num_threads(args.threads)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
