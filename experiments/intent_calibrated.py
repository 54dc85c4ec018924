"""A decoder calibrated to each pilot, on pilots of designs no decoder was built on, and in shared control.

``intent.py`` shows that the default decoder, whose action model is the project's pilot population, misses the
held-out target (mean error <= 0.10 at step 100) on pilots of other designs. Here every pilot first flies ``K``
calibration episodes alone with the target known (seeds ``--calibration-seed`` + i, other episodes than the test
ones); :class:`~sb3_hrlpc.shared_control.intent.CalibratedIntentDecoder` learns that pilot's action model from them
(no model of any design), and is then measured on the test episodes of ``intent.py`` (``--episodes`` per pilot,
episode i of a group flown by its pilot i mod n with seed ``--test-seed`` + i) beside the default decoder.

Groups: the 12 ``volunteers``; ``held_out`` (Gymnasium's heuristic and its surrogates) and ``held_out_2``
(``GlideSlopePilot`` and its variants); and ``held_out_3``, the planner, written by another engineer who did not
read the decoders; the calibrated decoder first saw it *after* its settings were fixed on the other groups (its
held-out check); and ``held_out_4``, the phase-based pilot, and ``held_out_5``, the perceptual pilot (bearing and
time to contact), both written the same way later, which no decoder met before this benchmark ran. All five outside
designs are in ``benchmarks/outside_pilots.py``.

Part 2 (``--shared-episodes`` > 0): shared control with the shipped copilot (``SharedControlPolicy.pretrained()``,
its settings), its saved decoder against a decoder calibrated to each pilot (``K`` = ``--shared-k``), on the
held-out groups: win, crash and fidelity per pilot, paired episodes.

Writes ``intent_calibrated.{md,csv,png}`` under ``--out``.

    python -m experiments.intent_calibrated --episodes 15 --k 5 10 20 30 --shared-episodes 20
"""

from __future__ import annotations

import argparse
import csv
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch as th
from tqdm import tqdm

from benchmarks.intent import REPORT_STEPS, per_pilot_curves
from benchmarks.pilot_groups import DECODING_GROUPS, PILOT_GROUPS
from benchmarks.shared_control import shipped_arbitration
from sb3_hrlpc import SharedControlPolicy
from sb3_hrlpc.common.reporting import markdown_table
from sb3_hrlpc.shared_control import evaluate_shared_control
from sb3_hrlpc.shared_control.intent import CalibratedIntentDecoder, collect_pilot_rollouts, default_intent_decoder
from sb3_hrlpc.shared_control.intent import target_errors as errors_of

RESULTS = Path(__file__).parent / "results"


def groups() -> dict[str, list]:
    """The pilot groups, fresh pilots each call."""
    return {name: PILOT_GROUPS[name]() for name in GROUPS}


GROUPS = DECODING_GROUPS


#: The calibrated decoders measured: (variant, label, fit options). "joined" is ``calibrate_intent_decoder``'s
#: (the default's models beside the calibrated one, rho fitted); the others are the decoders before it.
VARIANTS = (
    ("joined", "calibrated K={k}", {}),
    ("alone", "calibrated K={k}, alone", {"population_weight": 0.0}),
    ("fixed rho, alone", "calibrated K={k}, rho 0.5 fixed, alone", {"population_weight": 0.0, "learn_repeat": False}),
)


def decode_group(pilots: list, ks: list[int], args: argparse.Namespace) -> tuple[list[dict], dict]:
    """Per pilot and decoder, the mean error at each reported step; and the calibrated decoders of ``--shared-k``."""
    horizon = max(REPORT_STEPS) + 1
    test = collect_pilot_rollouts(pilots, args.episodes * len(pilots), seed=args.test_seed, max_steps=horizon)
    rows, kept = [], {}
    default = per_pilot_curves(errors_of(default_intent_decoder(), test), test.pilot_names)
    for pilot in pilots:
        rows.append(
            dict(pilot=pilot.name, decoder="default", k=0, variant="default", **_at_steps(default[pilot.name][0]))
        )
    for pilot in tqdm(pilots, desc="calibrating", leave=False):
        mine = test.subset(test.pilot_names == pilot.name)
        for k in ks:  # what calibrate_intent_decoder does, and the decoders before it
            calibration = collect_pilot_rollouts([pilot], k, seed=args.calibration_seed, max_steps=300)
            for variant, label, options in VARIANTS:
                decoder, history = CalibratedIntentDecoder.fit(
                    calibration, seed=args.calibration_seed, lags=args.lags, **options
                )
                curve = per_pilot_curves(errors_of(decoder, mine), mine.pilot_names)[pilot.name][0]
                rows.append(
                    dict(
                        pilot=pilot.name,
                        decoder=label.format(k=k),
                        k=k,
                        variant=variant,
                        rho=history.repeat_probability,
                        accuracy=history.accuracy,
                        **_at_steps(curve),
                    )
                )
                if k == args.shared_k and variant == "joined":
                    kept[pilot.name] = decoder
    return rows, kept


def _at_steps(curve: np.ndarray) -> dict[str, float]:
    return {f"step {s}": float(curve[s]) for s in REPORT_STEPS}


def shared_control(group: str, pilots: list, decoders: dict, args: argparse.Namespace) -> list[dict]:
    """Shared control with the shipped copilot: its own decoder against one calibrated to each pilot."""
    base = shipped_arbitration()
    rows = []
    for pilot in tqdm(pilots, desc=f"shared control, {group}", leave=False):
        for label, intent in (
            ("shipped decoder", base.intent),
            (f"calibrated K={args.shared_k}", decoders[pilot.name]),
        ):
            policy = SharedControlPolicy(
                base.model, base.alpha, base.beta, intent=intent, member=base.member, similarity=base.similarity,
                min_q_range=base.min_q_range, override_action=base.override_action, cost_memory=base.cost_memory,
            )  # fmt: skip
            modes = ("pilot", "shared") if label == "shipped decoder" else ("shared",)
            frame = evaluate_shared_control(policy, [pilot], args.shared_episodes, seed=args.test_seed, modes=modes)
            for row in frame.to_frame().to_dict("records"):
                setting = "pilot alone" if row["mode"] == "pilot" else label
                rows.append(dict(group=group, setting=setting, **{k: row[k] for k in _SHARED_COLUMNS}))
    return rows


_SHARED_COLUMNS = ("pilot", "win_rate", "crash_rate", "fidelity")


def plot(table: pd.DataFrame, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4))
    for group, rows in table.groupby("group", sort=False):
        line = None
        for variant, style in (("joined", "-"), ("alone", "--"), ("fixed rho, alone", ":")):
            part = rows[rows["variant"] == variant].sort_values("k")
            color = None if line is None else line[0].get_color()
            drawn = ax.plot(part["k"], part["step 100"], marker="o" if style == "-" else ".", ls=style, color=color,
                            label=group if style == "-" else None)  # fmt: skip
            line = drawn if line is None else line
        ax.axhline(float(rows[rows["k"] == 0]["step 100"].iloc[0]), color=line[0].get_color(), ls="-.", lw=0.8)
    ax.axhline(0.10, color="k", lw=1, ls="--", label="target 0.10")
    ax.set_xlabel("K (solid: joined; dashed: alone; dotted: rho 0.5 fixed, alone; dash-dot: the default)")
    ax.set_ylabel("mean target error at step 100")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=15, help="test episodes per pilot")
    parser.add_argument("--k", type=int, nargs="+", default=[5, 10, 20, 30], help="calibration episodes K")
    parser.add_argument("--calibration-seed", type=int, default=0, help="calibration episodes use this + i")
    parser.add_argument("--test-seed", type=int, default=100_000, help="test episodes use this + i")
    parser.add_argument("--shared-episodes", type=int, default=20, help="shared-control episodes per pilot (0: skip)")
    parser.add_argument("--shared-k", type=int, default=30, help="K of the decoders used in shared control")
    parser.add_argument(
        "--lags", type=int, nargs="*", default=[], help="the calibrated decoders' lags (reaction delays, steps)"
    )
    parser.add_argument("--out", type=Path, default=RESULTS, help="results folder")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    command = shlex.join(["python", "-m", "experiments.intent_calibrated", *(sys.argv[1:] if argv is None else argv)])
    started = time.perf_counter()
    ks = sorted(set(args.k) | ({args.shared_k} if args.shared_episodes > 0 else set()))

    per_pilot, shared = [], []
    for group, pilots in groups().items():
        rows, decoders = decode_group(pilots, ks, args)
        per_pilot += [dict(group=group, **row) for row in rows]
        if args.shared_episodes > 0 and group != "volunteers":
            shared += shared_control(group, pilots, decoders, args)
        print(group, "done", flush=True)
    per_pilot = pd.DataFrame(per_pilot)
    steps = [f"step {s}" for s in REPORT_STEPS]
    table = per_pilot.groupby(["group", "decoder", "k", "variant"], sort=False)[steps].mean().reset_index()
    table.to_csv(args.out / "intent_calibrated.csv", index=False, quoting=csv.QUOTE_MINIMAL)
    per_pilot.to_csv(args.out / "intent_calibrated.pilots.csv", index=False)
    plot(table, args.out / "intent_calibrated.png")

    elapsed = time.perf_counter() - started
    lines = [
        "# A decoder calibrated to each pilot, on pilots of designs no decoder was built on",
        "",
        f"Command: `{command}` ({elapsed:.0f} s on one CPU thread)",
        "",
        "Mean absolute target error (observation units; pad half-width 0.2), averaged over each group's pilots, on "
        f"the test episodes of `intent.py` ({args.episodes} per pilot, seeds {args.test_seed} + i). `default`: "
        "`default_intent_decoder()` (the pilot population's action models). `calibrated K`: "
        "`calibrate_intent_decoder(pilot, n_episodes=K)`, one decoder per pilot, fitted on K episodes the pilot "
        f"flew alone with the target known (seeds {args.calibration_seed} + i; eps 0.1, 2 x 64 tanh, 40 epochs, lags "
        f"{tuple(args.lags) or 'none'}): the calibrated model joined to the default decoder's 10 pilot models in one "
        "posterior (prior 0.5 each side), its repeat probability rho fitted with it (both added later). "
        "`calibrated K, alone`: the calibrated model alone (`population_weight=0`), rho fitted; `calibrated K, rho "
        "0.5 fixed, alone`: the earlier decoder (the model fitted alone by cross-entropy, rho 0.5). "
        "`held_out_3` (`benchmarks/outside_pilots.py`, a model-predictive planner written by another engineer without "
        "reading the decoders) met the calibrated decoder only after its settings were fixed on the other groups; "
        "`held_out_4` (`benchmarks/outside_pilots.py`, a phase-based pilot with pulsed engines) and `held_out_5` "
        "(`benchmarks/outside_pilots.py`, a perceptual pilot steering by the pad's bearing and braking by time to "
        "contact), "
        "written the same way later, were added after those settings were fixed. The fitted rho was "
        "chosen after every group had been seen; run with another `--test-seed` for episodes it was not chosen on.",
        "",
        markdown_table(table, index=False, floatfmt=".3f"),
        "",
        "![error at step 100 against K](intent_calibrated.png)",
        "",
        f"## Per pilot at step 100 (default against calibrated K={max(ks)})",
        "",
    ]
    pivot = per_pilot[per_pilot["k"].isin([0, max(ks)])].pivot_table(  # both calibrated variants
        index=["group", "pilot"], columns="decoder", values="step 100", sort=False
    )
    lines += [markdown_table(pivot.reset_index(), index=False, floatfmt=".3f"), ""]
    if shared:
        frame = pd.DataFrame(shared)
        frame.to_csv(args.out / "intent_calibrated.shared.csv", index=False)
        means = frame.groupby(["group", "setting"], sort=False)[["win_rate", "crash_rate", "fidelity"]].mean()
        lines += [
            "## Shared control on the held-out groups: the shipped decoder against a calibrated one",
            "",
            f"The shipped copilot with its settings; {args.shared_episodes} paired episodes per pilot (seeds "
            f"{args.test_seed} + j). Fidelity = share of steps executing the pilot's own action. Means over each "
            "group's pilots:",
            "",
            markdown_table(means.reset_index(), index=False, floatfmt=".3f"),
            "",
            "Per pilot:",
            "",
            markdown_table(frame, index=False, floatfmt=".2f"),
            "",
        ]
    (args.out / "intent_calibrated.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
