"""A decoder that learns each pilot from their landings in shared control: no target shown, no calibration session.

``intent_calibrated.py`` shows that a decoder calibrated to a pilot meets the held-out target (mean error <= 0.10 at
step 100) on three of five outside designs, but it needs a calibration session with the target shown.
:class:`~sb3_hrlpc.shared_control.intent.AdaptiveIntentDecoder` starts as the default decoder and learns from use:
every shared-control episode that lands on the pad is kept, labelled with the landing x, and after 10, 20, ...
landings a :class:`~sb3_hrlpc.shared_control.intent.CalibratedIntentDecoder` is fitted on them.

Each pilot flies ``--use-episodes`` shared-control episodes in order (seeds ``--use-seed`` + j) with the shipped
copilot (``SharedControlPolicy.pretrained()``, its settings) whose decoder is an ``AdaptiveIntentDecoder``. Then:

1. **Decoding.** The decoder learned after ``k`` landings (``--k``: refitted here on the first ``k`` kept
   landings, exactly the fit the decoder made at that point) is measured on the test episodes of ``intent.py``
   (``--episodes`` solo flights per pilot, seeds ``--test-seed`` + i), beside the default decoder; mean target error
   at step 100, and the labels' error (landing x against the true target).
2. **Shared control.** The same episodes flown by the shipped copilot with its own decoder (pinned:
   ``default_intent_decoder()`` remembering pilots, ``shipped_with_default_decoder()``), and by
   the pilot alone:
   win, crash and fidelity, over all episodes and over the second half (when the decoder has learned).

Groups: the 12 ``volunteers`` and the five outside designs ``held_out`` .. ``held_out_5`` (``pilot_groups.py``), none
of which the decoder's settings were chosen on except by the scratch check described in ``docs/results.md``.

Writes ``intent_from_use.{md,csv,png}`` (and ``.pilots.csv``, ``.shared.csv``) under ``--out``.

    python -m experiments.intent_from_use --use-episodes 50 --k 10 20 30 40 --episodes 15 --workers 2
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd
import torch as th

from benchmarks.intent import per_pilot_curves
from benchmarks.pilot_groups import DECODING_GROUPS, PILOT_GROUPS
from benchmarks.shared_control import shipped_with_default_decoder
from sb3_hrlpc import SharedControlPolicy
from sb3_hrlpc.common.reporting import markdown_table
from sb3_hrlpc.envs import LunarLanderTarget
from sb3_hrlpc.shared_control import evaluate_shared_control
from sb3_hrlpc.shared_control.intent import (
    AdaptiveIntentDecoder,
    CalibratedIntentDecoder,
    collect_pilot_rollouts,
    default_intent_decoder,
)
from sb3_hrlpc.shared_control.intent import target_errors as errors_of
from sb3_hrlpc.shared_control.intent.adaptive import landings_dataset

RESULTS = Path(__file__).parent / "results"
GROUPS = DECODING_GROUPS
RATES = ("win_rate", "crash_rate", "fidelity")


def episode_targets(seeds: list[int]) -> dict[int, float]:
    """The target x each seed gives (the env draws it at reset)."""
    env = LunarLanderTarget()
    try:
        return {seed: float(env.reset(seed=seed)[1]["target_x"]) for seed in seeds}
    finally:
        env.close()


def run_group(group: str, args: argparse.Namespace) -> tuple[list[dict], list[dict]]:
    """One group: the decoders' errors per pilot, and the shared-control rates per pilot and setting."""
    th.set_num_threads(1)
    pilots = PILOT_GROUPS[group]()
    test = collect_pilot_rollouts(pilots, args.episodes * len(pilots), seed=args.test_seed, max_steps=101)
    adaptive = AdaptiveIntentDecoder(lags=args.lags, min_human_share=args.min_human_share)
    learning = SharedControlPolicy.pretrained(intent=adaptive)
    learned_run = evaluate_shared_control(learning, pilots, args.use_episodes, seed=args.use_seed, modes=("shared",))
    shipped_run = evaluate_shared_control(
        shipped_with_default_decoder(), pilots, args.use_episodes, seed=args.use_seed, modes=("pilot", "shared")
    )
    seeds = [args.use_seed + j for j in range(args.use_episodes)]
    targets = episode_targets(seeds)
    episodes = learned_run.episodes_frame()
    shipped_frame = shipped_run.episodes_frame()

    errors, shared = [], []
    default = per_pilot_curves(errors_of(default_intent_decoder(), test), test.pilot_names)
    for env, pilot in enumerate(pilots):
        mine = test.subset(test.pilot_names == pilot.name)
        memory = adaptive.pilots[env]
        mine_flown = episodes[episodes["pilot"] == pilot.name]
        kept = (mine_flown["outcome"] == "landed") & (  # the landings the decoder kept (see min_human_share)
            mine_flown["pilot_action_steps"] / mine_flown["steps"] >= args.min_human_share
        )
        landed_seeds = mine_flown[kept]["seed"]
        label_errors = np.abs(np.array([x for _, x in memory.landings]) - [targets[s] for s in landed_seeds])
        errors.append(dict(group=group, pilot=pilot.name, decoder="default", k=0, step_100=default[pilot.name][0][100]))
        for k in args.k:
            if memory.n_landings < k:
                continue
            decoder, _ = CalibratedIntentDecoder.fit(
                landings_dataset(memory.landings[:k]), epochs=adaptive.epochs, seed=adaptive.seed,
                **adaptive.fit_settings,
            )  # fmt: skip
            curve = per_pilot_curves(errors_of(decoder, mine), mine.pilot_names)[pilot.name][0]
            errors.append(
                dict(
                    group=group, pilot=pilot.name, decoder=f"learned after {k} landings", k=k, step_100=curve[100],
                    label_error=float(label_errors[:k].mean()), rho=decoder.repeat_probability,
                )
            )  # fmt: skip
        for setting, frame, mode in (
            ("pilot alone", shipped_frame, "pilot"),
            ("shipped decoder", shipped_frame, "shared"),
            ("adaptive decoder", episodes, "shared"),
        ):
            rows = frame[(frame["pilot"] == pilot.name) & (frame["mode"] == mode)]
            for part, chosen in (("all", rows), ("second half", rows[rows["seed"] >= seeds[len(seeds) // 2]])):
                shared.append(dict(group=group, pilot=pilot.name, setting=setting, episodes=part, **rates(chosen)))
    print(group, "done", flush=True)
    return errors, shared


def rates(episodes: pd.DataFrame) -> dict[str, float]:
    """Win, crash and fidelity of some episodes (``EvaluationResults.episodes_frame`` rows)."""
    return dict(
        win_rate=float((episodes["outcome"] == "landed").mean()),
        crash_rate=float((episodes["outcome"] == "crashed").mean()),
        fidelity=float(episodes["pilot_action_steps"].sum() / episodes["steps"].sum()),  # as evaluate_shared_control
        n=len(episodes),
    )


def plot(table: pd.DataFrame, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4))
    for group, rows in table.groupby("group", sort=False):
        learned = rows[rows["k"] > 0].sort_values("k")
        (line,) = ax.plot(learned["k"], learned["step_100"], marker="o", label=group)
        ax.axhline(float(rows[rows["k"] == 0]["step_100"].iloc[0]), color=line.get_color(), ls=":", lw=0.8)
    ax.axhline(0.10, color="k", lw=1, ls="--", label="target 0.10")
    ax.set_xlabel("landings on the pad learned from (dotted: the default decoder)")
    ax.set_ylabel("mean target error at step 100")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--use-episodes", type=int, default=50, help="shared-control episodes each pilot flies")
    parser.add_argument("--use-seed", type=int, default=0, help="the shared-control episodes use this + j")
    parser.add_argument("--k", type=int, nargs="+", default=[10, 20, 30, 40], help="landings learned from")
    parser.add_argument("--episodes", type=int, default=15, help="test episodes per pilot")
    parser.add_argument("--test-seed", type=int, default=100_000, help="test episodes use this + i")
    parser.add_argument("--lags", type=int, nargs="*", default=[], help="the learned models' lags (steps)")
    parser.add_argument(
        "--min-human-share", type=float, default=0.0, help="keep only landings whose human share is at least this"
    )
    parser.add_argument("--groups", nargs="+", default=list(GROUPS), choices=GROUPS, help="pilot groups")
    parser.add_argument("--workers", type=int, default=1, help="processes (one group each at a time)")
    parser.add_argument("--out", type=Path, default=RESULTS, help="results folder")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    command = shlex.join(["python", "-m", "experiments.intent_from_use", *(sys.argv[1:] if argv is None else argv)])
    started = time.perf_counter()
    with ProcessPoolExecutor(max_workers=max(1, args.workers)) as pool:
        results = list(pool.map(run_group, args.groups, [args] * len(args.groups)))
    errors = pd.DataFrame([row for rows, _ in results for row in rows])
    shared = pd.DataFrame([row for _, rows in results for row in rows])
    table = errors.groupby(["group", "decoder", "k"], sort=False).agg(
        step_100=("step_100", "mean"), label_error=("label_error", "mean"), pilots=("pilot", "size")
    )
    table = table.reset_index()
    table.to_csv(args.out / "intent_from_use.csv", index=False)
    errors.to_csv(args.out / "intent_from_use.pilots.csv", index=False)
    shared.to_csv(args.out / "intent_from_use.shared.csv", index=False)
    plot(table, args.out / "intent_from_use.png")
    means = shared.groupby(["group", "setting", "episodes"], sort=False)[list(RATES)].mean().reset_index()
    elapsed = time.perf_counter() - started
    lines = [
        "# A decoder that learns each pilot from their landings in shared control",
        "",
        f"Command: `{command}` ({elapsed:.0f} s, {args.workers} process(es), one CPU thread each)",
        "",
        f"Each pilot flew {args.use_episodes} shared-control episodes in order (seeds {args.use_seed} + j) with the "
        f"shipped copilot and `AdaptiveIntentDecoder(min_human_share={args.min_human_share})` (lags "
        f"{tuple(args.lags) or 'none'}): the default decoder until the pilot's 10th landing on the pad, then the "
        "default's models joined by a model fitted on the landings, labelled with the landing x (no target shown). "
        f"`learned after k landings`: that decoder, measured on the test episodes of `intent.py` ({args.episodes} "
        f"solo flights per pilot, seeds {args.test_seed} + i): mean absolute target error at step 100 (pad "
        "half-width 0.2), averaged over the group's pilots that had landed k times (`pilots`). `label_error`: mean "
        "|landing x - target| of the landings learned from.",
        "",
        markdown_table(table, index=False, floatfmt=".3f"),
        "",
        "![error at step 100 against landings](intent_from_use.png)",
        "",
        "## Per pilot at step 100",
        "",
        markdown_table(
            errors.pivot_table(
                index=["group", "pilot"], columns="decoder", values="step_100", sort=False
            ).reset_index(),
            index=False,
            floatfmt=".3f",
        ),  # fmt: skip
        "",
        "## Shared control while it learns",
        "",
        "The same episodes (paired seeds): the pilot alone, the shipped copilot with its own decoder, and the shipped "
        "copilot with the adaptive decoder. `second half`: the episodes from the "
        f"{args.use_episodes // 2 + 1}th on. Fidelity = share of steps executing the pilot's own action. Means over "
        "each group's pilots:",
        "",
        markdown_table(means, index=False, floatfmt=".3f"),
        "",
        "Per pilot:",
        "",
        markdown_table(shared, index=False, floatfmt=".2f"),
        "",
    ]
    (args.out / "intent_from_use.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines[:12]))


if __name__ == "__main__":
    main()
