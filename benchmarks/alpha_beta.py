"""The effect of alpha and beta on shared control, for three kinds of volunteer: the trade-off they make.

Sweeps a grid of ``alpha`` (tolerance for suboptimal human actions) and ``beta`` (tolerance for dangerous ones) with
a trained HRLPC model and the default intent decoder, for a good, a noisy and a poor volunteer, on the same seeded
episodes for every cell, with the ``Omega`` sets over ``--over`` (see ``SharedControlPolicy``). Every cell reports
win rate, crash rate and fidelity (the share of steps on which the volunteer's own action is executed). Writes
``alpha_beta.{md,csv,png}`` (heat maps) and ``alpha_beta_pareto.png`` (win rate against fidelity, each
volunteer's Pareto front marked) under ``--out``.

    python -m benchmarks.alpha_beta --model benchmarks/results/models/copilot_hrlpc.zip --episodes 20
"""

from __future__ import annotations

import argparse
import itertools
import pathlib
import sys
import time

import numpy as np
import pandas as pd
import torch as th

from sb3_hrlpc import HRLPC, SharedControlPolicy
from sb3_hrlpc.common.reporting import markdown_table
from sb3_hrlpc.pilots import volunteer_population
from sb3_hrlpc.shared_control import default_intent_decoder, evaluate_shared_control

VOLUNTEERS = {
    "good": "volunteer_01_steady",
    "noisy": "volunteer_03_jittery",
    "poor": "volunteer_08_clumsy",
}


def pareto_front(points: np.ndarray) -> np.ndarray:
    """The points ``(fidelity, win)`` that no other point beats in both, sorted by fidelity."""
    keep = [p for p in points if not any((q[0] >= p[0]) and (q[1] >= p[1]) and (q != p).any() for q in points)]
    return np.array(sorted({tuple(p) for p in keep}))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", required=True, help="a trained HRLPC .zip")
    parser.add_argument("--member", default=None, help="the assisting member (default: the best active one)")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--grid", type=float, nargs="+", default=[0.0, 0.25, 0.5, 0.75, 1.0])
    parser.add_argument("--seed", type=int, default=200_000)
    parser.add_argument("--out", default="benchmarks/results")
    parser.add_argument("--tag", default="", help="suffix of the output files (alpha_beta_<tag>.md ...)")
    parser.add_argument("--over", default="all", choices=["constraint", "supported", "all"], help="Omega's actions")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    started = time.time()
    model = HRLPC.load(args.model)
    by_name = {v.name: v for v in volunteer_population()}
    volunteers = {kind: by_name[name] for kind, name in VOLUNTEERS.items()}
    rows = []
    for kind, volunteer in volunteers.items():
        alone = evaluate_shared_control(None, [volunteer], args.episodes, seed=args.seed, modes=("pilot",)).rows[0]
        rows.append({"kind": kind, "alpha": np.nan, "beta": np.nan, **alone})
        for alpha, beta in itertools.product(args.grid, args.grid):
            policy = SharedControlPolicy(
                model, alpha, beta, intent=default_intent_decoder(), member=args.member, arbitration_actions=args.over
            )
            result = evaluate_shared_control(policy, [volunteer], args.episodes, seed=args.seed, modes=("shared",))
            rows.append({"kind": kind, "alpha": alpha, "beta": beta, **result.rows[0]})
    frame = pd.DataFrame(rows)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = f"alpha_beta_{args.tag}" if args.tag else "alpha_beta"
    frame.to_csv(out / f"{stem}.csv", index=False)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(volunteers), figsize=(4 * len(volunteers), 7), squeeze=False)
    for col, kind in enumerate(volunteers):
        shared = frame[(frame["kind"] == kind) & frame["alpha"].notna()]
        for row, metric in enumerate(("win_rate", "fidelity")):
            grid = shared.pivot_table(index="beta", columns="alpha", values=metric)
            ax = axes[row][col]
            image = ax.imshow(grid.to_numpy(), origin="lower", vmin=0, vmax=1, cmap="viridis")
            ax.set_xticks(range(len(grid.columns)), [f"{a:g}" for a in grid.columns])
            ax.set_yticks(range(len(grid.index)), [f"{b:g}" for b in grid.index])
            ax.set_xlabel("alpha")
            ax.set_ylabel("beta")
            ax.set_title(f"{kind} ({VOLUNTEERS[kind]})\n{metric.replace('_', ' ')}", fontsize=9)
            for (i, j), value in np.ndenumerate(grid.to_numpy()):
                ax.text(j, i, f"{value:.2f}", ha="center", va="center", color="w", fontsize=7)
    fig.colorbar(image, ax=axes.ravel().tolist(), shrink=0.6)
    fig.savefig(out / f"{stem}.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for kind, color in zip(volunteers, ("tab:green", "tab:orange", "tab:red"), strict=False):
        shared = frame[(frame["kind"] == kind) & frame["alpha"].notna()]
        ax.scatter(shared["fidelity"], shared["win_rate"], s=14, alpha=0.5, color=color)
        front = pareto_front(shared[["fidelity", "win_rate"]].to_numpy())
        ax.plot(front[:, 0], front[:, 1], "-o", ms=4, color=color, label=f"{kind} (Pareto front)")
        alone = frame[(frame["kind"] == kind) & frame["alpha"].isna()].iloc[0]
        ax.scatter([1.0], [alone["win_rate"]], marker="*", s=120, color=color, edgecolor="k", zorder=5)
    ax.set_xlabel("fidelity (share of steps executing the volunteer's action)")
    ax.set_ylabel("win rate")
    ax.set_title(f"alpha x beta grid, Omega over {args.over}; star = volunteer alone", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / f"{stem}_pareto.png", dpi=110)
    plt.close(fig)

    command = " ".join(["python", "-m", "benchmarks.alpha_beta", *(argv if argv is not None else sys.argv[1:])])
    member = args.member or model.best_member().name
    lines = [
        "# alpha and beta: measured effect on three kinds of volunteer",
        "",
        f"Command: `{command}`",
        "",
        f"Model `{args.model}` ({model.num_timesteps} training steps), member `{member}`, default intent decoder; "
        f"{args.episodes} episodes per cell, seeds {args.seed} + j (the same episodes in every cell); Omega over "
        f"`{args.over}`. "
        f"Wall time {time.time() - started:.0f} s.",
        "",
    ]
    for kind, volunteer in volunteers.items():
        sub = frame[frame["kind"] == kind]
        alone = sub[sub["alpha"].isna()].iloc[0]
        shared = sub[sub["alpha"].notna()]
        lines += [
            f"## {kind}: `{volunteer.name}`",
            "",
            f"Alone: win {alone['win_rate']:.2f}, crash {alone['crash_rate']:.2f}. Over the grid the override share "
            f"runs from {shared['override_rate'].min():.2f} to {shared['override_rate'].max():.2f} and the win rate "
            f"from {shared['win_rate'].min():.2f} to {shared['win_rate'].max():.2f}. Shared control, win rate "
            "(rows beta, columns alpha):",
            "",
            markdown_table(shared.pivot_table(index="beta", columns="alpha", values="win_rate"), floatfmt=".2f"),
            "",
            "Crash rate:",
            "",
            markdown_table(shared.pivot_table(index="beta", columns="alpha", values="crash_rate"), floatfmt=".2f"),
            "",
            "Fraction of steps overridden:",
            "",
            markdown_table(shared.pivot_table(index="beta", columns="alpha", values="override_rate"), floatfmt=".2f"),
            "",
        ]
    (out / f"{stem}.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
