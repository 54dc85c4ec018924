"""The arbitration's options, chosen together on the tuning pilots and checked on the test pilots.

Three options of :class:`~sb3_hrlpc.SharedControlPolicy` change how it shares control (``docs/results.md``):

- ``override_action``: what is executed when the human is overridden, the paper's ``a*`` over all actions
  (``"best"``) or the assisting member's own greedy action over its constraint (``"member"``);
- ``min_q_range`` (``m``): the Q-range floor, below which a human action costing at most ``(1 - beta) m`` is kept;
- ``cost_memory`` (``lambda``): a budget that the executed actions' recent costs spend, taken off the tolerance for
  the human's next action, so that cheap mistakes that repeat are overridden (``CostBudget``; ``none``: no budget).

1. **Choose** on the *tuning* pilots (``--tuning-groups``, default the knowledge pilots of ``pilot_population()``;
   none is a test pilot): every
   combination of the grid, ``--alpha`` and ``--beta`` fixed, the same seeded episodes. The rule, stated before
   looking: the most tuning pilots meeting the per-pilot targets (``shared_control.target_checks``); then
   the highest mean win rate; within 0.01 of it, the lowest crash rate, then the highest fidelity.
2. **Check** on the *test* pilots (``--test-groups``, default the 12 volunteers and the literature's 4 surrogates),
   beside the copilot's own options, the paper's rule
   (``best``, ``m = 0``, no budget) and the floor alone (``best``, ``m = 5``, no budget), with the targets per pilot.

Writes ``arbitration_options.{md,csv,png}`` under ``--out``.

    python -m experiments.arbitration_options --episodes 12 --test-episodes 20
"""

from __future__ import annotations

import argparse
import itertools
import pathlib
import shlex
import sys
import time
from typing import NamedTuple

import pandas as pd
import torch as th

from benchmarks.pilot_groups import pilots_of
from benchmarks.shared_control import (
    add_tuning_test_arguments,
    evaluate_settings,
    shipped_arbitration,
    summarise_settings,
    target_sections,
)
from sb3_hrlpc import SharedControlPolicy
from sb3_hrlpc.common.reporting import markdown_table


class Options(NamedTuple):
    """One combination of the arbitration's options."""

    override_action: str
    min_q_range: float
    cost_memory: float | None

    @property
    def label(self) -> str:
        memory = "none" if self.cost_memory is None else f"{self.cost_memory:g}"
        return f"{self.override_action} m={self.min_q_range:g} lambda={memory}"


PAPER = Options("best", 0.0, None)
FLOOR_ONLY = Options("best", 5.0, None)


def with_options(base: SharedControlPolicy, alpha: float, beta: float, options: Options) -> SharedControlPolicy:
    """``base``'s network, member, decoder and similarity with thresholds ``alpha``, ``beta`` and ``options``."""
    return SharedControlPolicy(
        base.model,
        alpha,
        beta,
        intent=base.intent,
        member=base.member,
        similarity=base.similarity,
        min_q_range=options.min_q_range,
        override_action=options.override_action,
        cost_memory=options.cost_memory,
    )


def grid(override_actions: list[str], floors: list[float], memories: list[float | None]) -> list[Options]:
    """Every combination of the three options."""
    return [Options(*combo) for combo in itertools.product(override_actions, floors, memories)]


def evaluate(
    base: SharedControlPolicy,
    alpha: float,
    beta: float,
    settings: list[Options],
    pilots: list,
    episodes: int,
    seed: int,
    desc: str,
) -> pd.DataFrame:
    """Per-pilot rows of the pilots alone and of shared control with each setting, on paired episodes."""
    policies = {options.label: with_options(base, alpha, beta, options) for options in settings}
    return evaluate_settings(base, policies, pilots, episodes, seed, desc)


def summarise(rows: pd.DataFrame, settings: list[Options]) -> pd.DataFrame:
    """Per setting: the options, how many pilots meet the targets, and the mean win, crash and fidelity."""
    table = summarise_settings(rows, [options.label for options in settings])
    table.insert(1, "override_action", [options.override_action for options in settings])
    table.insert(2, "m", [options.min_q_range for options in settings])
    table.insert(3, "cost_memory", [options.cost_memory for options in settings])
    return table


def choose(table: pd.DataFrame) -> str:
    """The stated rule: most targets met; then the highest win rate; within 0.01 of it, the lowest crash rate, then
    the highest fidelity. Returns the chosen setting's label."""
    best = table[table["targets_met"] == table["targets_met"].max()]
    near = best[best["win_rate"] >= best["win_rate"].max() - 0.01]
    return str(near.sort_values(["crash_rate", "fidelity"], ascending=[True, False]).iloc[0]["setting"])


def plot(table: pd.DataFrame, chosen: str, path: pathlib.Path) -> None:
    """Tuning pilots: win rate against fidelity for every setting, coloured by the targets met."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for action, marker in (("best", "o"), ("member", "s")):
        part = table[table["override_action"] == action]
        points = ax.scatter(
            part["fidelity"],
            part["win_rate"],
            c=part["targets_met"],
            cmap="viridis",
            vmin=0,
            vmax=table["targets_of"].max(),
            marker=marker,
            label=f"override with {action!r}",
        )
    row = table[table["setting"] == chosen].iloc[0]
    ax.scatter([row["fidelity"]], [row["win_rate"]], s=200, facecolors="none", edgecolors="red", label="chosen")
    fig.colorbar(points, ax=ax, label="tuning pilots meeting the targets")
    ax.set_xlabel("fidelity (share of steps executing the pilot's own action)")
    ax.set_ylabel("win rate")
    ax.set_title("Tuning pilots: every combination of the arbitration's options")
    ax.legend(loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _memory(value: str) -> float | None:
    return None if value.lower() == "none" else float(value)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_tuning_test_arguments(parser, episodes=12, name="arbitration_options")
    parser.add_argument("--alpha", type=float, default=0.6)
    parser.add_argument("--beta", type=float, default=0.6)
    parser.add_argument("--override-actions", nargs="+", default=["best", "member"], choices=["best", "member"])
    parser.add_argument("--floors", type=float, nargs="+", default=[0, 3, 5, 8, 12])
    parser.add_argument("--cost-memories", type=_memory, nargs="+", default=[None, 0.5, 0.8, 0.9, 0.95])
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    command = "python -m experiments.arbitration_options " + shlex.join(sys.argv[1:] if argv is None else argv)
    started = time.time()

    base = SharedControlPolicy.load(args.model) if args.model else shipped_arbitration()
    settings = grid(args.override_actions, args.floors, args.cost_memories)
    tuning_pilots = pilots_of(args.tuning_groups)
    tuning_rows = evaluate(
        base, args.alpha, args.beta, settings, tuning_pilots, args.episodes, args.seed, "tuning pilots"
    )
    tuning = summarise(tuning_rows, settings)
    chosen_label = choose(tuning)
    chosen = next(options for options in settings if options.label == chosen_label)

    own = Options(base.override_action, base.min_q_range, base.cost_memory)  # the copilot's own (shipped) options
    checked = list(dict.fromkeys([PAPER, FLOOR_ONLY, own, chosen]))
    test_pilots = pilots_of(args.test_groups)
    test_rows = evaluate(
        base, args.alpha, args.beta, checked, test_pilots, args.test_episodes, args.test_seed, "test pilots"
    )
    test = summarise(test_rows, checked)

    args.out.mkdir(parents=True, exist_ok=True)
    pd.concat([tuning_rows.assign(group="tuning"), test_rows.assign(group="test")]).to_csv(
        args.out / f"{args.name}.csv", index=False
    )
    plot(tuning, chosen_label, args.out / f"{args.name}.png")

    lines = [
        "# The arbitration's options: chosen on the tuning pilots, checked on the test pilots",
        "",
        f"Command: `{command}`",
        "",
        f"Copilot: {args.model or 'the shipped copilot (`sb3_hrlpc/data/copilot.zip`)'}, member `{base.member}`, "
        f"alpha {args.alpha}, beta {args.beta}, Omega over all actions, its saved intent decoder. Tuning pilots: "
        f"{len(tuning_pilots)} ({', '.join(args.tuning_groups)}; `benchmarks/pilot_groups.py`), {args.episodes} "
        f"episodes each (seeds {args.seed} + j). Test pilots: {len(test_pilots)} ({', '.join(args.test_groups)}), "
        f"{args.test_episodes} episodes each (seeds {args.test_seed} + j). Fidelity = share of steps executing the "
        "pilot's own action. Targets per pilot (the project's): a pilot who lands >= 0.9 alone keeps its win rate "
        "within 0.05 with <= 15% of its steps overridden; a pilot who lands <= 0.3 alone reaches >= 0.85 wins and "
        "<= 0.05 crashes. Wall time "
        f"{time.time() - started:.0f} s.",
        "",
        "## 1. Tuning pilots: every setting (means over pilots)",
        "",
        markdown_table(tuning.drop(columns=["override_action", "m", "cost_memory"]), index=False, floatfmt=".3f"),
        "",
        "Chosen by the stated rule (most targets met; then the highest win rate; within 0.01, the lowest crash rate, "
        f"then the highest fidelity): **{chosen_label}**.",
        "",
        f"## 2. Test pilots (means over the {len(test_pilots)} pilots)",
        "",
        markdown_table(test.drop(columns=["override_action", "m", "cost_memory"]), index=False, floatfmt=".3f"),
        "",
    ]
    lines += target_sections(test_rows, [options.label for options in checked], heading="###")
    (args.out / f"{args.name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
