"""Does a decoder that is unsure of the pilot's tuning hold up better on pilots of other designs?

The default decoder (``default_intent_decoder()``) explains a pilot's actions with 10 fixed tunings of one control
law. On three held-out designs its error at step 100 is *larger* than at step 0 (``intent_bound_designs.md``): no
tuning matches, and the posterior settles on a wrong target. ``gain_tolerant_intent_decoder()`` adds random gain
variants of the expert (every gain scaled by ``exp(U(-spread, spread))``) with prior weight 0.5 beside the
default's 10 models. This script measures it on the test episodes of ``intent.py`` and on a second, fresh set of
test episodes, for a small grid of its two settings (``spread``, ``epsilon``):

1. Mean target error over time per group (volunteers and the five held-out designs), each decoder, each test set.
2. **Leave one design out.** The grid's settings were looked at on the held-out designs, so the best setting's
   numbers flatter it. For each held-out design, the setting is picked on the *other* four designs' mean error at
   step 100 on the first test set; its error on the design left out is then read on the *second* test set.
3. Shared control (``--shared-episodes`` > 0): the shipped copilot (whose decoder is the default one, remembering
   each pilot's kind over its episodes) and the same copilot with ``gain_tolerant_intent_decoder()`` (its defaults,
   remembering pilots too), on paired episodes: win, crash and fidelity.

Writes ``intent_gain_tolerant.{md,csv,png}`` and ``intent_gain_tolerant.shared.csv`` under ``--out``::

    python -m experiments.intent_gain_tolerant --episodes 15 --shared-episodes 20 --workers 2
"""

from __future__ import annotations

import argparse
import inspect
import itertools
import shlex
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd
import torch as th

from benchmarks.intent import REPORT_STEPS, per_pilot_curves
from benchmarks.pilot_groups import DECODING_GROUPS, PILOT_GROUPS
from benchmarks.shared_control import shipped_with_default_decoder
from sb3_hrlpc import SharedControlPolicy
from sb3_hrlpc.common.reporting import markdown_table
from sb3_hrlpc.shared_control import evaluate_shared_control
from sb3_hrlpc.shared_control.intent import (
    collect_pilot_rollouts,
    default_intent_decoder,
    gain_tolerant_intent_decoder,
    remembering_pilots,
    target_errors,
)

RESULTS = Path(__file__).parent / "results"
GROUPS = DECODING_GROUPS
HELD_OUT = GROUPS[1:]
DEFAULT = "default"


def setting_name(spread: float, epsilon: float) -> str:
    return f"gain_tolerant spread={spread:g} eps={epsilon:g}"


def decoders(args: argparse.Namespace) -> dict:
    named = {DEFAULT: default_intent_decoder()}
    for spread, epsilon in itertools.product(args.spreads, args.epsilons):
        named[setting_name(spread, epsilon)] = gain_tolerant_intent_decoder(
            n_variants=args.variants, spread=spread, epsilon=epsilon
        )
    return named


def decode_group(group: str, test_seed: int, args: argparse.Namespace) -> list[dict]:
    """Every decoder's mean error over the group's pilots at the report steps, on one test set."""
    th.set_num_threads(1)
    pilots = PILOT_GROUPS[group]()
    test = collect_pilot_rollouts(pilots, args.episodes * len(pilots), seed=test_seed, max_steps=max(REPORT_STEPS) + 1)
    rows = []
    for name, decoder in decoders(args).items():
        started = time.perf_counter()
        curves = per_pilot_curves(np.abs(target_errors(decoder, test)), test.pilot_names)
        seconds = time.perf_counter() - started
        mean = np.nanmean(np.stack([curve for curve, _ in curves.values()]), axis=0)
        rows.append(
            dict(group=group, test_seed=test_seed, decoder=name, decode_s=seconds,
                 **{f"step {s}": float(mean[s]) for s in REPORT_STEPS})
        )  # fmt: skip
    print(group, test_seed, "decoded", flush=True)
    return rows


def shared_group(group: str, args: argparse.Namespace) -> list[dict]:
    """The shipped copilot with either decoder: per-pilot rates on paired episodes."""
    th.set_num_threads(1)
    pilots = PILOT_GROUPS[group]()
    rows = []
    shipped = shipped_with_default_decoder()  # the copilot as shipped, its decoder pinned
    tolerant = remembering_pilots(gain_tolerant_intent_decoder())  # the same memory, for a paired comparison
    for name, intent in ((DEFAULT, None), ("gain_tolerant (package defaults)", tolerant)):
        policy = shipped if intent is None else SharedControlPolicy.pretrained(intent=intent)
        modes = ("pilot", "shared") if intent is None else ("shared",)
        result = evaluate_shared_control(policy, pilots, args.shared_episodes, seed=args.shared_seed, modes=modes)
        for row in result.rows:
            setting = "pilot alone" if row["mode"] == "pilot" else name
            rows.append(dict(group=group, setting=setting, pilot=row["pilot"], win_rate=row["win_rate"],
                             crash_rate=row["crash_rate"], fidelity=row["fidelity"]))  # fmt: skip
    print(group, "shared control done", flush=True)
    return rows


def leave_one_design_out(frame: pd.DataFrame, first: int, second: int) -> pd.DataFrame:
    """For each held-out design: the setting best on the other designs (first test set), read on the second."""
    at_100 = frame.pivot_table(index=["test_seed", "decoder"], columns="group", values="step 100")
    settings = [d for d in at_100.loc[first].index if d != DEFAULT]
    rows = []
    for design in HELD_OUT:
        others = [d for d in HELD_OUT if d != design]
        chosen = min(settings, key=lambda s: float(at_100.loc[(first, s), others].mean()))
        rows.append(
            dict(design=design, chosen_on_the_others=chosen, error=float(at_100.loc[(second, chosen), design]),
                 default=float(at_100.loc[(second, DEFAULT), design]))
        )  # fmt: skip
    return pd.DataFrame(rows)


def plot(frame: pd.DataFrame, path: Path, package_setting: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    seeds = sorted(frame["test_seed"].unique())
    fig, axes = plt.subplots(1, len(seeds), figsize=(5.5 * len(seeds), 4), sharey=True, squeeze=False)
    for ax, seed in zip(axes[0], seeds, strict=True):
        rows = frame[frame["test_seed"] == seed].set_index(["decoder", "group"])["step 100"]
        x = np.arange(len(GROUPS))
        for offset, name in ((-0.2, DEFAULT), (0.2, package_setting)):
            ax.bar(x + offset, [rows[(name, g)] for g in GROUPS], width=0.4, label=name)
        ax.axhline(0.10, color="k", ls="--", lw=1, label="target 0.10")
        ax.set_xticks(x, GROUPS, rotation=30, fontsize=8)
        ax.set_title(f"test episodes from seed {seed}")
        ax.set_ylabel("mean target error at step 100")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--episodes", type=int, default=15, help="test episodes per pilot and test set (0: shared control only)"
    )
    parser.add_argument("--test-seeds", type=int, nargs=2, default=[100_000, 600_000], help="the two test sets")
    parser.add_argument("--variants", type=int, default=150, help="gain variants of every gain-tolerant decoder")
    parser.add_argument("--spreads", type=float, nargs="+", default=[0.5, 0.7], help="the grid's spreads")
    parser.add_argument("--epsilons", type=float, nargs="+", default=[0.3, 0.5], help="the grid's epsilons")
    parser.add_argument("--shared-episodes", type=int, default=20, help="shared-control episodes per pilot (0: none)")
    parser.add_argument("--shared-seed", type=int, default=100_000, help="shared-control episodes use this + j")
    parser.add_argument("--workers", type=int, default=1, help="processes")
    parser.add_argument("--name", default="intent_gain_tolerant", help="the result files' name")
    parser.add_argument("--out", type=Path, default=RESULTS, help="results folder")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    command = shlex.join(
        ["python", "-m", "experiments.intent_gain_tolerant", *(sys.argv[1:] if argv is None else argv)]
    )
    started = time.perf_counter()
    first, second = args.test_seeds
    if args.episodes < 0 or args.shared_episodes < 0 or args.episodes + args.shared_episodes == 0:
        parser.error("--episodes and --shared-episodes must be >= 0, and one of them > 0")

    with ProcessPoolExecutor(args.workers) as pool:
        tests = (first, second) if args.episodes > 0 else ()
        decoded = [pool.submit(decode_group, g, s, args) for s in tests for g in GROUPS]
        shared = [pool.submit(shared_group, g, args) for g in GROUPS] if args.shared_episodes > 0 else []
        frame = pd.DataFrame([row for job in decoded for row in job.result()])
        shared_frame = pd.DataFrame([row for job in shared for row in job.result()])
    name = args.name

    lines = [
        "# A decoder unsure of the pilot's tuning: the default's models plus random gain variants of the expert",
        "",
        f"Command: `{command}` ({time.perf_counter() - started:.0f} s, {args.workers} processes, one CPU thread each)",
        "",
    ]
    if len(frame):
        lines += decoding_report(frame, args, name)
    if len(shared_frame):
        shared_frame.to_csv(args.out / f"{name}.shared.csv", index=False)
        means = shared_frame.groupby(["group", "setting"], sort=False)[["win_rate", "crash_rate", "fidelity"]].mean()
        lines += [
            f"## Shared control: the shipped copilot, {args.shared_episodes} paired episodes per pilot "
            f"(seeds {args.shared_seed} + j), means over each group's pilots",
            "",
            "`default`: the copilot as shipped (its decoder: `default_intent_decoder()`, remembering pilots); "
            "`gain_tolerant`: the same copilot with `gain_tolerant_intent_decoder()`, remembering pilots. Fidelity: "
            "the share of steps that executed the pilot's own action.",
            "",
            markdown_table(means.reset_index(), index=False, floatfmt=".3f"),
            "",
        ]
    (args.out / f"{name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def decoding_report(frame: pd.DataFrame, args: argparse.Namespace, name: str) -> list[str]:
    """Write the decoding CSV and plot; return the decoding sections of the report."""
    first, second = args.test_seeds
    frame.to_csv(args.out / f"{name}.csv", index=False)
    defaults = inspect.signature(gain_tolerant_intent_decoder).parameters
    package_setting = setting_name(defaults["spread"].default, defaults["epsilon"].default)  # or the grid's last
    if package_setting not in set(frame["decoder"]):
        package_setting = str(frame["decoder"].iloc[-1])
    plot(frame, args.out / f"{name}.png", package_setting)
    lodo = leave_one_design_out(frame, first, second)
    lines = [
        f"Pilots fly alone, {args.episodes} episodes per pilot and test set (episode i: seed test_seed + i, as in "
        "`intent.py`). Error: |estimate - target| (observation units; pad half-width 0.2), averaged over the episodes "
        "still running at that step, then over the group's pilots. `default`: `default_intent_decoder()`. "
        f"`gain_tolerant`: `gain_tolerant_intent_decoder(n_variants={args.variants}, spread, epsilon)`, the "
        "default's 10 models (prior weight 0.5) plus that many random gain variants of the expert (0.5), repeat "
        "probability 0.5. `decode_s`: seconds to decode the group's episodes (one thread). The target is "
        "<= 0.10 at step 100 on the held-out designs; `intent_bound_designs.md` shows that `held_out_4` cannot "
        "meet it with any decoder.",
        "",
    ]
    for seed in (first, second):
        rows = frame[frame["test_seed"] == seed].drop(columns="test_seed")
        lines += [f"## Test episodes from seed {seed}", "", markdown_table(rows, index=False, floatfmt=".3f"), ""]
    at_100 = frame.pivot_table(index=["decoder"], columns=["test_seed", "group"], values="step 100", sort=False)
    at_100.columns = [f"{group} ({seed})" for seed, group in at_100.columns]
    lines += [
        "## Leave one design out (chosen on the other four designs, first test set; read on the second)",
        "",
        markdown_table(lodo, index=False, floatfmt=".3f"),
        "",
        f"Mean over the five designs: {lodo['error'].mean():.3f}, the default {lodo['default'].mean():.3f}.",
        "",
        "## Step 100, every decoder (columns: test set, group)",
        "",
        markdown_table(at_100.reset_index(), index=False, floatfmt=".3f"),
        "",
    ]
    return lines


if __name__ == "__main__":
    main()
