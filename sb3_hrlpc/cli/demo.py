"""``hrlpc demo``: the whole method end to end on a fresh install, with a table of results."""

from __future__ import annotations

import argparse
import pathlib
import time
from typing import Any

from sb3_hrlpc.cli.common import (
    DEFAULT_OUT,
    LOOSE_MEMBER_OPTIONS,
    MODEL_FILE,
    add_command,
    add_overwrite_option,
    check_writable,
    fraction,
    frame_table,
    make_console,
    make_training_env,
    output_folder,
    positive_int,
    print_results,
    random_seed,
    refuse_to_replace,
)

#: What ``hrlpc demo`` writes in ``--out`` (beside its TensorBoard logs, which add a run each time).
OUTPUTS = ("pilots.csv", MODEL_FILE, "copilot.zip", "shared_control.csv", "shared_control.png", "trade_off.csv")


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Add ``hrlpc demo`` and its options to the subparsers ``sub``."""
    demo = add_command(sub, "demo", "the whole method end to end, with a table of results", run)
    demo.add_argument("--timesteps", type=positive_int, default=20_000, help="HRLPC training steps")
    demo.add_argument("--episodes", type=positive_int, default=10, help="evaluation episodes per volunteer and mode")
    demo.add_argument("--pilot-episodes", type=positive_int, default=20, help="episodes per pilot in the pilot table")
    demo.add_argument(
        "--alpha",
        type=fraction,
        default=0.6,
        help="alpha in [0, 1], the tolerance for suboptimal human actions",
    )
    demo.add_argument(
        "--beta",
        type=fraction,
        default=0.6,
        help="beta in [0, 1], the tolerance for dangerous human actions",
    )
    demo.add_argument(
        "--paper-settings",
        action="store_true",
        help="train with the paper's learner settings instead of the tuned ones (see hrlpc train --help)",
    )
    demo.add_argument("--seed", type=random_seed, default=0, help="seed of training and of the evaluation episodes")
    demo.add_argument(
        "--out", type=output_folder, default=f"{DEFAULT_OUT}/demo", help="folder for logs, models, CSV and plots"
    )
    add_overwrite_option(demo, "the outputs of an earlier demo in OUT (its tables, model, copilot and plot)")
    return demo


def run(args: argparse.Namespace) -> int:
    """The whole method on a fresh install: pilots, HRLPC training, shared control with volunteers."""
    import numpy as np
    import pandas as pd

    from sb3_hrlpc import HRLPC, SharedControlPolicy
    from sb3_hrlpc.constraints import graded_constraint_family
    from sb3_hrlpc.envs import LunarLanderTarget
    from sb3_hrlpc.hrlpc.learner_settings import learner_settings
    from sb3_hrlpc.pilots import pilot_population, run_episode, volunteer_population
    from sb3_hrlpc.shared_control.evaluation import evaluate_shared_control
    from sb3_hrlpc.shared_control.intent import default_intent_decoder

    console = make_console()
    out = pathlib.Path(args.out)
    refuse_to_replace([out / name for name in OUTPUTS], args.overwrite, "--out folder")
    check_writable(out)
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
    console.print(frame_table(pilots_frame, f"Pilots alone, {args.pilot_episodes} episodes each"))

    console.rule("2. HRLPC training: one masked QR-DQN member per constraint, UCB exploration, elimination")
    constraints = graded_constraint_family(pilot_population()[:5])
    model = HRLPC(
        "MlpPolicy",
        make_training_env(args.seed),
        constraints=constraints,
        tensorboard_log=str(out / "tensorboard"),
        seed=args.seed,
        **LOOSE_MEMBER_OPTIONS,
        **learner_settings("paper" if args.paper_settings else "tuned"),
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
    # the defaults of SharedControlPolicy: an override executes the member's own action (measured best for a newly
    # trained model: experiments/results/default_arbitration.md)
    copilot = SharedControlPolicy(model, alpha=args.alpha, beta=args.beta, intent=default_intent_decoder())
    copilot_path = out / "copilot.zip"
    copilot.save(copilot_path)
    results = evaluate_shared_control(
        copilot, volunteer_population(), args.episodes, seed=args.seed + 10_000, progress_bar=True
    )
    print_results(
        console,
        results,
        f"Volunteers alone (pilot), the agent alone and told the target (agent), and shared control, where the agent "
        f"must infer the target ({args.episodes} episodes each)",
    )
    summary = results.to_frame().groupby("mode", sort=False)[["win_rate", "crash_rate", "fidelity"]].mean()
    console.print(frame_table(summary.reset_index(), "Mean over volunteers (agent: told the target)"))
    csv_path = results.to_csv(out / "shared_control.csv")
    plot_path = results.plot(out / "shared_control.png")

    console.rule("4. The trade-off the thresholds make: win rate against fidelity")
    trade_off = []
    grid = sorted({(0.0, 0.0), (args.alpha, args.beta), (0.9, 0.8), (1.0, 1.0)})
    settings = [(a, b, "member", 0.0, None) for a, b in grid]
    settings.append((0.6, 0.3, "best", 0.0, None))  # the paper's exact rule (PAPER_ARBITRATION)
    try:  # the copilot shipped with the package: the same method, trained far longer than this demo's model
        shipped = SharedControlPolicy.pretrained()
    except FileNotFoundError:
        shipped = None
    else:  # its floor and budget: keep control where it is cheap (the floor), but not cheap mistakes that repeat
        settings.append((args.alpha, args.beta, "member", shipped.min_q_range, shipped.cost_memory))
    for alpha, beta, override, floor, memory in settings:
        policy = SharedControlPolicy(
            model,
            alpha=alpha,
            beta=beta,
            intent=default_intent_decoder(),
            override_action=override,
            min_q_range=floor,
            cost_memory=memory,
        )
        shared = evaluate_shared_control(
            policy, volunteer_population(), args.episodes, seed=args.seed + 10_000, modes=("shared",)
        ).to_frame()
        trade_off.append(
            {
                "alpha": alpha,
                "beta": beta,
                "override_action": override,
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
        frame_table(
            trade_off_frame,
            "Mean over volunteers: higher alpha and beta follow the human less often (lower fidelity) and override "
            "more of their mistakes; override_action best is the paper's rule; a Q-range floor (min_q_range, "
            "return units) keeps the human's action where "
            "every action is about as good, and a cost budget (cost_memory) overrides cheap mistakes that repeat",
        )
    )
    if shipped is not None:
        frame = evaluate_shared_control(
            shipped, volunteer_population(), args.episodes, seed=args.seed + 10_000, modes=("shared",)
        ).to_frame()
        row = frame[["win_rate", "crash_rate", "fidelity"]].mean().to_frame().T
        console.print(
            frame_table(
                row,
                f"The shipped copilot (SharedControlPolicy.pretrained(): 80k training steps, alpha {shipped.alpha}, "
                f"beta {shipped.beta}, Q-range floor {shipped.min_q_range:g}, cost budget {shipped.cost_memory}; its "
                "decoder learns from each volunteer's outcomes which kind of pilot flies), same volunteers and "
                "episodes",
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
