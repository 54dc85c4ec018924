"""A copilot that learns from outcomes whom to trust: chosen on the tuning pilots, checked on the test pilots.

The arbitration judges the human one step at a time, with one setting for every pilot. ``arbitration_options.py``
found that no setting brings the late, noisy pilots to their target (>= 0.85 wins, <= 0.05 crashes) without
overriding the skilled pilots on most steps: their one-step costs look alike. Their outcomes do not. With an
:class:`~sb3_hrlpc.shared_control.OutcomeTrust` the copilot starts by trusting every pilot (its own settings) and,
after an episode of that pilot that did not end landed on the target, flies that pilot cautiously: ``beta_c``,
floor ``m_c``, overrides with the member's own action; after ``patience`` landings in a row it trusts again
(``none``: never); with ``probation`` k, after k cautious episodes it flies a trusted trial (``--probations``).

Every pilot flies its episodes in seed order, and the copilot is told each outcome (``evaluate_shared_control`` does
this for a copilot with a trust), as it would be by one person flying in turn; the first episodes of every pilot are
flown trusting, and they count.

1. **Choose** on the *tuning* pilots (the knowledge pilots of ``pilot_population()``; none is a test pilot): every
   ``(beta_c, m_c, patience)`` of the grid, and no trust (the shipped copilot as it is). The rule, stated before
   looking (``arbitration_options.py``'s): the most tuning pilots meeting the per-pilot targets; then the
   highest mean win rate; within 0.01 of it, the lowest crash rate, then the highest fidelity.
2. **Check** on the *test* pilots (the 12 volunteers and the literature's 4 surrogates): the shipped copilot without
   and with the chosen trust, targets per pilot.

"The copilot as shipped" is the shipped network and arbitration without what the shipped copilot learns from
outcomes (``benchmarks.shared_control.shipped_arbitration``, the shipped file before it learned from outcomes:
``benchmarks/results/copilot_no_trust.zip``), so that every trust here is measured against, and on top of, the same
copilot.

Writes ``trust.{md,csv,png}`` under ``--out``.

    python -m experiments.trust --episodes 20 --test-episodes 20
"""

from __future__ import annotations

import argparse
import itertools
import pathlib
import shlex
import sys
import time
from typing import Any, NamedTuple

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
from experiments.arbitration_options import choose
from sb3_hrlpc import SharedControlPolicy
from sb3_hrlpc.common.reporting import markdown_table
from sb3_hrlpc.shared_control import OutcomeTrust
from sb3_hrlpc.shared_control.intent import remembering_pilots

NO_TRUST = "no trust (the copilot as shipped)"
REMEMBERING = "no trust, decoder remembers pilots"
SHIPPED = "the copilot as shipped"


class TrustSetting(NamedTuple):
    """One trust of the grid; ``beta is None``: no trust."""

    beta: float | None
    min_q_range: float = 0.0
    patience: int | None = None
    cost_memory: float | None = None
    relax_budget: bool = False
    probation: int | None = None

    @property
    def label(self) -> str:
        if self.beta is None:
            return NO_TRUST
        patience = "never" if self.patience is None else str(self.patience)
        label = f"beta_c={self.beta:g}, m_c={self.min_q_range:g}, patience={patience}"
        label = label if self.cost_memory is None else f"{label}, lambda_c={self.cost_memory:g}"
        label = label if self.probation is None else f"{label}, probation={self.probation}"
        return f"{label}, relaxed budget" if self.relax_budget else label

    def trust(self) -> OutcomeTrust | None:
        if self.beta is None:
            return None
        return OutcomeTrust(
            self.beta,
            self.min_q_range,
            self.patience,
            cost_memory=self.cost_memory,
            relax_budget=self.relax_budget,
            probation=self.probation,
        )


def with_trust(
    base: SharedControlPolicy, setting: TrustSetting, cost_memory: Any = "own", intent: Any = None
) -> SharedControlPolicy:
    """``base`` (every setting of it, its cost budget replaced by ``cost_memory`` unless ``"own"``, its decoder by
    ``intent`` unless ``None``) with ``setting``'s trust."""
    return SharedControlPolicy(
        base.model,
        base.alpha,
        base.beta,
        intent=base.intent if intent is None else intent,
        member=base.member,
        similarity=base.similarity,
        min_q_range=base.min_q_range,
        override_action=base.override_action,
        cost_memory=base.cost_memory if cost_memory == "own" else cost_memory,
        trust=setting.trust(),
    )


def remembering(base: SharedControlPolicy) -> SharedControlPolicy:
    """``base`` with a copy of its Bayesian decoder that remembers pilots (``remember_pilots=True``)."""
    try:
        decoder = remembering_pilots(base.intent)
    except TypeError as e:
        raise SystemExit(f"--remember-pilots: {e}") from None
    return with_trust(base, TrustSetting(None), intent=decoder)


def plot(test_rows: pd.DataFrame, labels: list[str], path: pathlib.Path) -> None:
    """Test pilots: win rate against fidelity per pilot, without and with the chosen trust (arrows)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    before = test_rows[test_rows["setting"] == labels[0]].set_index("pilot")
    after = test_rows[test_rows["setting"] == labels[1]].set_index("pilot")
    fig, ax = plt.subplots(figsize=(7, 5))
    ax.scatter(before["fidelity"], before["win_rate"], color="tab:gray", label=labels[0])
    ax.scatter(after["fidelity"], after["win_rate"], color="tab:blue", label=f"with trust: {labels[1]}")
    for pilot in after.index:
        ax.annotate(
            "",
            xy=(after.loc[pilot, "fidelity"], after.loc[pilot, "win_rate"]),
            xytext=(before.loc[pilot, "fidelity"], before.loc[pilot, "win_rate"]),
            arrowprops=dict(arrowstyle="->", color="tab:blue", alpha=0.5),
        )
    ax.axhline(0.85, color="k", ls=":", lw=1, label="weak-pilot target 0.85")
    ax.set_xlabel("fidelity (share of steps executing the pilot's own action)")
    ax.set_ylabel("win rate (landed on target)")
    ax.set_title("Test pilots: shared control without and with a trust", fontsize=10)
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _patience(value: str) -> int | None:
    return None if value == "never" else int(value)


def _memory(value: str) -> Any:
    return value if value == "own" else (None if value == "none" else float(value))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_tuning_test_arguments(parser, episodes=20, name="trust")
    parser.add_argument("--betas", type=float, nargs="+", default=[0.8, 0.9, 1.0], help="beta_c of the grid")
    parser.add_argument("--floors", type=float, nargs="+", default=[0.0, 3.0], help="m_c of the grid")
    parser.add_argument(
        "--patience", type=_patience, nargs="+", default=[None, 5, 10], help="patience of the grid ('never': none)"
    )
    parser.add_argument(
        "--probations",
        type=_patience,
        nargs="+",
        default=[None],
        help="probation of the grid: cautious episodes before a trusted trial ('never': no trials)",
    )
    parser.add_argument(
        "--cost-memories", type=_memory, nargs="+", default=[None], help="lambda_c of the grid ('none': no budget)"
    )
    parser.add_argument(
        "--trusting-cost-memory",
        type=_memory,
        default="own",
        help="the cost budget while trusting: 'own' (the copilot's), 'none' or a lambda",
    )
    parser.add_argument(
        "--relax-budget",
        action="store_true",
        help="every trust of the grid flies a pilot whose last episode landed without the copilot's cost budget",
    )
    parser.add_argument(
        "--remember-pilots",
        action="store_true",
        help="the copilot's decoder remembers each pilot's kind across its episodes (remember_pilots), every setting",
    )
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    command = "python -m experiments.trust " + shlex.join(sys.argv[1:] if argv is None else argv)
    started = time.time()

    shipped = SharedControlPolicy.load(args.model) if args.model else shipped_arbitration()
    base = remembering(shipped) if args.remember_pilots else shipped
    combos = itertools.product(args.betas, args.floors, args.patience, args.cost_memories, args.probations)
    settings = [
        TrustSetting(None),
        *(
            TrustSetting(beta, floor, patience, memory, relax_budget=args.relax_budget, probation=probation)
            for beta, floor, patience, memory, probation in combos
        ),
    ]
    own = args.trusting_cost_memory == "own"
    tuning_pilots, test_pilots = pilots_of(args.tuning_groups), pilots_of(args.test_groups)

    def label(setting: TrustSetting) -> str:
        if setting.beta is None and not own:
            return f"no trust (cost budget {args.trusting_cost_memory})"
        if setting.beta is None and args.remember_pilots:
            return REMEMBERING
        return setting.label

    # with a decoder that remembers pilots, the copilot as shipped competes too
    references = {NO_TRUST: shipped} if args.remember_pilots else {}
    candidates = {**references, **{label(s): with_trust(base, s, args.trusting_cost_memory) for s in settings}}
    tuning_rows = evaluate_settings(base, candidates, tuning_pilots, args.episodes, args.seed, "tuning pilots")
    tuning = summarise_settings(tuning_rows, list(candidates))
    chosen_label = choose(tuning)

    checked = {**references, label(TrustSetting(None)): candidates[label(TrustSetting(None))]}
    checked[chosen_label] = candidates[chosen_label]
    if not own:  # the copilot with its own budget and no trust, for reference
        checked = {SHIPPED: shipped, **checked}
    test_rows = evaluate_settings(base, checked, test_pilots, args.test_episodes, args.test_seed, "test pilots")
    test = summarise_settings(test_rows, list(checked))

    args.out.mkdir(parents=True, exist_ok=True)
    pd.concat([tuning_rows.assign(group="tuning"), test_rows.assign(group="test")]).to_csv(
        args.out / f"{args.name}.csv", index=False
    )
    labels = list(checked)
    if chosen_label != labels[0]:
        plot(test_rows, [labels[0], chosen_label], args.out / f"{args.name}.png")
    trusting = "its own settings" if own else f"its own settings with the cost budget {args.trusting_cost_memory}"
    if args.relax_budget:
        trusting += " (a pilot whose last episode landed without the cost budget: `relax_budget`)"
    if args.remember_pilots:
        trusting += "; its decoder remembers each pilot's kind across its episodes (`remember_pilots`)"

    lines = [
        "# A copilot that learns from outcomes whom to trust: chosen on the tuning pilots, checked on the test pilots",
        "",
        f"Command: `{command}`",
        "",
        f"Copilot: {args.model or 'the shipped copilot (`sb3_hrlpc/data/copilot.zip`)'} ({base}), with an "
        f"`OutcomeTrust`: trusting, it arbitrates with {trusting}; after an episode that did not end landed on "
        "the target it flies that pilot with `beta_c`, floor `m_c` and budget `lambda_c` (none unless given), "
        "overriding with the member's own action, "
        "until `patience` landings in a row (with `probation` k: after k cautious episodes a trusted trial, the "
        "wait doubling after each failed one). Each pilot flies its episodes in seed order and the copilot is told "
        f"each outcome; every episode counts, the first ones flown trusting. Tuning pilots: {len(tuning_pilots)} "
        f"({', '.join(args.tuning_groups)}; `benchmarks/pilot_groups.py`), {args.episodes} episodes each (seeds "
        f"{args.seed} + j). Test pilots: {len(test_pilots)} ({', '.join(args.test_groups)}), {args.test_episodes} "
        f"episodes each (seeds {args.test_seed} + j). Fidelity = share of steps executing the pilot's own action. "
        "Targets per pilot (the project's): a pilot who lands >= 0.9 alone keeps its win rate within 0.05 with <= 15% "
        "of its steps overridden; a pilot who lands <= 0.3 alone reaches >= 0.85 wins and <= 0.05 crashes. Wall time "
        f"{time.time() - started:.0f} s.",
        "",
        "## 1. Tuning pilots: every setting (means over pilots)",
        "",
        markdown_table(tuning, index=False, floatfmt=".3f"),
        "",
        "Chosen by the stated rule (most targets met; then the highest win rate; within 0.01, the lowest crash rate, "
        f"then the highest fidelity): **{chosen_label}**.",
        "",
        f"## 2. Test pilots (means over the {len(test_pilots)} pilots)",
        "",
        markdown_table(test, index=False, floatfmt=".3f"),
        "",
        f"![win rate against fidelity, per test pilot]({args.name}.png)",
        "",
    ]
    lines += target_sections(test_rows, labels, heading="###")
    (args.out / f"{args.name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
