"""The arbitration's Q-range floor ``m``: chosen on the tuning pilots, checked on the test pilots.

The paper's thresholds are fractions of the range ``Q(a*) - Q(a')``. Where that range is small, the test magnifies
differences the critic cannot resolve and a skilled pilot is overridden on steps that do not matter; the floor
``m`` (``SharedControlPolicy(min_q_range=m)``, see ``sb3_hrlpc/shared_control/arbitration.py``) makes the fractions
apply to ``max(Q(a*) - Q(a'), m)``.

1. **Choose** ``m`` on the *tuning* pilots, the knowledge pilots of ``pilot_population()`` (the copilot's constraints
   were built from them; none of the test pilots is among them): shared control with each ``m`` of ``--floors``,
   the others fixed (``--alpha``, ``--beta``), on the same seeded episodes. The rule, stated before looking: the
   ``m`` with the highest mean win rate; ties (within 0.01) go to the lower crash rate, then the higher fidelity.
2. **Check** it on the *test* pilots, the 12 volunteers and the literature's 4 surrogates (``shared_control.py``),
   beside ``m = 0`` (the paper's rule), with the per-pilot targets.

Writes ``arbitration_floor.{md,csv,png}`` under ``--out``.

    python -m experiments.arbitration_floor --episodes 12 --test-episodes 20
"""

from __future__ import annotations

import argparse
import pathlib
import shlex
import sys
import time

import pandas as pd
import torch as th

from benchmarks.pilot_groups import surrogate_pilots
from benchmarks.shared_control import shipped_arbitration, target_sections
from sb3_hrlpc import SharedControlPolicy
from sb3_hrlpc.common.reporting import markdown_table
from sb3_hrlpc.pilots import pilot_population, volunteer_population
from sb3_hrlpc.shared_control import evaluate_shared_control


def with_floor(base: SharedControlPolicy, alpha: float, beta: float, m: float) -> SharedControlPolicy:
    """``base``'s network, member, decoder and similarity with thresholds ``alpha``, ``beta`` and floor ``m``."""
    return SharedControlPolicy(
        base.model, alpha, beta, intent=base.intent, member=base.member, similarity=base.similarity, min_q_range=m
    )


def sweep(
    base: SharedControlPolicy, alpha: float, beta: float, floors: list[float], pilots: list, episodes: int, seed: int
) -> pd.DataFrame:
    """Mean win, crash and fidelity over ``pilots`` for each floor (paired episodes), and the pilots alone."""
    rows = []
    alone = evaluate_shared_control(base, pilots, episodes, seed=seed, modes=("pilot",)).to_frame()
    rows.append(dict(setting="pilot alone", m=float("nan"), **_means(alone)))
    for m in floors:
        policy = with_floor(base, alpha, beta, m)
        frame = evaluate_shared_control(policy, pilots, episodes, seed=seed, modes=("shared",)).to_frame()
        rows.append(dict(setting=f"m={m:g}", m=m, **_means(frame)))
    return pd.DataFrame(rows)


def _means(frame: pd.DataFrame) -> dict[str, float]:
    return dict(
        win_rate=frame["win_rate"].mean(),
        crash_rate=frame["crash_rate"].mean(),
        fidelity=frame["fidelity"].mean(),
        min_pilot_win=frame["win_rate"].min(),
    )


def choose(table: pd.DataFrame) -> float:
    """The stated rule: highest win rate; within 0.01 of it, the lowest crash rate, then the highest fidelity."""
    shared = table[table["setting"] != "pilot alone"]
    near = shared[shared["win_rate"] >= shared["win_rate"].max() - 0.01]
    return float(near.sort_values(["crash_rate", "fidelity"], ascending=[True, False]).iloc[0]["m"])


def plot(table: pd.DataFrame, chosen: float, path: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shared = table[table["setting"] != "pilot alone"]
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for column, color in (("win_rate", "tab:green"), ("fidelity", "tab:blue"), ("crash_rate", "tab:red")):
        ax.plot(shared["m"], shared[column], marker="o", color=color, label=column.replace("_", " "))
    ax.axvline(chosen, ls="--", color="gray", label=f"chosen m = {chosen:g}")
    ax.set_xlabel("Q-range floor m (return units; 0 = the paper's rule)")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title("Tuning pilots: shared control against the floor m")
    ax.legend(loc="center right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default=None, help="a copilot file (default: the shipped copilot)")
    parser.add_argument("--alpha", type=float, default=0.6)
    parser.add_argument("--beta", type=float, default=0.6)
    parser.add_argument("--floors", type=float, nargs="+", default=[0, 2, 3, 4, 5, 6, 7, 8, 10])
    parser.add_argument("--episodes", type=int, default=12, help="episodes per tuning pilot and floor")
    parser.add_argument("--test-episodes", type=int, default=20, help="episodes per test pilot and setting")
    parser.add_argument("--seed", type=int, default=900_000, help="first episode seed on the tuning pilots")
    parser.add_argument("--test-seed", type=int, default=100_000, help="first episode seed on the test pilots")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path(__file__).parent / "results")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    command = "python -m experiments.arbitration_floor " + shlex.join(sys.argv[1:] if argv is None else argv)
    started = time.time()

    base = SharedControlPolicy.load(args.model) if args.model else shipped_arbitration()
    tuning = sweep(base, args.alpha, args.beta, args.floors, pilot_population(), args.episodes, args.seed)
    chosen = choose(tuning)

    test_pilots = volunteer_population() + surrogate_pilots()
    frames = []
    for i, m in enumerate(sorted({0.0, chosen})):
        policy = with_floor(base, args.alpha, args.beta, m)
        modes = ("pilot", "shared") if i == 0 else ("shared",)
        frame = evaluate_shared_control(policy, test_pilots, args.test_episodes, seed=args.test_seed, modes=modes)
        frame = frame.to_frame()
        frame["setting"] = frame["mode"].map({"pilot": "pilot alone", "shared": f"m={m:g}"})
        frames.append(frame)
    test = pd.concat(frames, ignore_index=True)
    test["m"] = test["setting"].str.removeprefix("m=").replace("pilot alone", "nan").astype(float)
    args.out.mkdir(parents=True, exist_ok=True)
    both = pd.concat([tuning.assign(group="tuning"), test.assign(group="test")], ignore_index=True)
    both.to_csv(args.out / "arbitration_floor.csv", index=False)  # one header; the group column tells them apart
    plot(tuning, chosen, args.out / "arbitration_floor.png")

    summary = test.groupby("setting", sort=False).agg(
        win_rate=("win_rate", "mean"), crash_rate=("crash_rate", "mean"), fidelity=("fidelity", "mean")
    )
    lines = [
        "# The arbitration's Q-range floor m: chosen on the tuning pilots, checked on the test pilots",
        "",
        f"Command: `{command}`",
        "",
        f"Copilot: {args.model or 'the shipped copilot (`sb3_hrlpc/data/copilot.zip`)'}, member `{base.member}`, "
        f"alpha {args.alpha}, beta {args.beta}, Omega over all actions, its saved intent decoder. Tuning pilots: the "
        f"{len(pilot_population())} knowledge pilots of `pilot_population()`, {args.episodes} episodes each (seeds "
        f"{args.seed} + j). Test pilots: the 12 volunteers and 4 surrogates, {args.test_episodes} episodes each "
        f"(seeds {args.test_seed} + j). Fidelity = share of steps executing the pilot's own action. Wall time "
        f"{time.time() - started:.0f} s.",
        "",
        "## 1. Tuning pilots: every floor (means over pilots)",
        "",
        markdown_table(tuning.drop(columns="m"), index=False, floatfmt=".3f"),
        "",
        f"Chosen by the stated rule (highest win rate; within 0.01, lowest crash, then highest fidelity): **m = "
        f"{chosen:g}**.",
        "",
        "## 2. Test pilots (means over the 16 pilots)",
        "",
        markdown_table(summary, floatfmt=".3f"),
        "",
    ]
    lines += target_sections(test, [s for s in test["setting"].unique() if s != "pilot alone"], heading="###")
    (args.out / "arbitration_floor.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
