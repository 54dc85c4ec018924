"""The decoded target when the copilot flies: what it costs, what the decoder's biased pilot models do to it, and a
decoder that learns from outcomes which kind of pilot flies.

``late_pilot.py`` found that the member alone (alpha = beta = 1, overriding with its own action) lands about 0.9
of the test pilots' episodes with the decoded target and every one with the true target, so every cautious
copilot (``trust.py``) is bounded by the decoder *in the closed loop*, where the copilot flies most steps and the
pilot only proposes. This benchmark measures that bound for two decoders:

- ``default``: :func:`~sb3_hrlpc.shared_control.intent.default_intent_decoder`, a joint posterior over the 10 pilots
  of ``pilot_population()`` and 41 targets;
- ``without biased models``: the same decoder without the two pilots who aim beside the target
  (``pilot_04_aims_left``, ``pilot_05_aims_right``). With them in the family, an expert aiming at ``g`` and a biased
  pilot aiming at ``g`` from a pad beside it explain the same actions, so the posterior over the pad is split
  between ``g`` and ``g`` minus the bias. Its *mean* lies between them, and near the edge of the target range, where
  one side is cut off, it is pulled toward the centre.
- ``remembers pilots``: the default decoder with ``remember_pilots=True``: each pilot flies its episodes in order,
  and after each one the posterior over the models, weighed by what the outcome says about the pad, is the prior of
  the next (closed loop only: the open loop has no outcomes).

For each decoder, on the 16 test pilots (12 volunteers, 4 surrogates), ``--episodes`` paired episodes each:

1. **closed loop**: shared control with the member alone and with the shipped copilot's settings, and, for
   reference, the member alone with the true target (``evaluate_shared_control``'s ``agent`` mode);
2. **open loop**: the decoder's mean target error at step 100 with each pilot flying alone, per pilot group
   (``benchmarks/pilot_groups.py``), as ``intent.py`` measures it.

Nothing is chosen here. Writes ``closed_loop_decoding.{md,csv}`` under ``--out``.

    python -m experiments.closed_loop_decoding --episodes 20 --open-loop-episodes 15
"""

from __future__ import annotations

import argparse
import pathlib
import shlex
import sys
import time

import numpy as np
import pandas as pd
import torch as th

from benchmarks.intent import per_pilot_curves
from benchmarks.pilot_groups import PILOT_GROUPS, pilots_of
from benchmarks.shared_control import shipped_arbitration
from sb3_hrlpc.common.reporting import markdown_table
from sb3_hrlpc.pilots import pilot_population
from sb3_hrlpc.shared_control import evaluate_shared_control
from sb3_hrlpc.shared_control.intent import (
    BayesianIntentDecoder,
    IntentDecoder,
    collect_pilot_rollouts,
    default_intent_decoder,
    target_errors,
)

#: The copilots of part 1: the member alone (its own action on every override, the pilot honoured only when optimal)
#: and the shipped copilot's own settings (``{}``: none replaced).
COPILOTS = {
    "member alone": dict(alpha=1.0, beta=1.0, override_action="member", cost_memory=None, min_q_range=0.0),
    "shipped settings": {},
}
#: The step at which the open-loop error is read (the target: <= 0.10 there).
STEP = 100


def decoders(closed: bool = True) -> dict[str, IntentDecoder]:
    """Fresh decoders of this benchmark, by name (``closed``: with the one that needs outcomes, which the open loop
    has none of, so there it is the default decoder)."""
    unbiased = [pilot for pilot in pilot_population() if "aims" not in pilot.name]
    remembering = default_intent_decoder()
    remembering.remember_pilots = True
    return {
        "default": default_intent_decoder(),
        "without biased models": BayesianIntentDecoder(unbiased, epsilon=0.3, repeat_probability=0.5),
        **({"remembers pilots": remembering} if closed else {}),
    }


def test_pilots() -> list:
    """The 12 volunteers and the literature's 4 surrogates, fresh."""
    return pilots_of(["volunteers", "surrogates"])


def closed_loop(episodes: int, seed: int) -> pd.DataFrame:
    """Part 1: shared control per decoder and copilot, and the member alone with the true target."""
    frames = []
    for decoder_name in decoders():
        for copilot_name, settings in COPILOTS.items():
            policy = shipped_arbitration(intent=decoders()[decoder_name], **settings)
            frame = evaluate_shared_control(policy, test_pilots(), episodes, seed=seed, modes=("shared",))
            frames.append(frame.to_frame().assign(decoder=decoder_name, copilot=copilot_name))
    member = shipped_arbitration(**COPILOTS["member alone"])
    frame = evaluate_shared_control(member, test_pilots(), episodes, seed=seed, modes=("agent",))
    frames.append(frame.to_frame().assign(decoder="true target", copilot="member alone"))
    return pd.concat(frames, ignore_index=True)


def open_loop(groups: list[str], episodes: int, seed: int) -> pd.DataFrame:
    """Part 2: mean target error at :data:`STEP` per decoder and group (mean over the group's pilots)."""
    rows = []
    for group in groups:
        pilots = pilots_of([group])
        data = collect_pilot_rollouts(pilots, episodes * len(pilots), seed=seed, max_steps=STEP + 1)
        for name, decoder in decoders(closed=False).items():
            curves = per_pilot_curves(target_errors(decoder, data), data.pilot_names)
            error = float(np.nanmean([mean[STEP] for mean, _ in curves.values()]))
            rows.append(dict(decoder=name, group=group, error_at_step_100=error))
    return pd.DataFrame(rows)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=20, help="closed-loop episodes per pilot (default: 20)")
    parser.add_argument("--seed", type=int, default=100_000, help="first seed of both parts")
    parser.add_argument("--open-loop-episodes", type=int, default=15, help="open-loop episodes per pilot")
    parser.add_argument(
        "--groups",
        nargs="+",
        default=["volunteers", "surrogates", *(g for g in sorted(PILOT_GROUPS) if g.startswith("held_out"))],
        choices=sorted(PILOT_GROUPS),
        help="the open-loop pilot groups",
    )
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path(__file__).parent / "results")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    command = "python -m experiments.closed_loop_decoding " + shlex.join(sys.argv[1:] if argv is None else argv)
    started = time.time()

    closed = closed_loop(args.episodes, args.seed)
    opened = open_loop(args.groups, args.open_loop_episodes, args.seed)
    args.out.mkdir(parents=True, exist_ok=True)
    both = pd.concat([closed.assign(part="closed_loop"), opened.assign(part="open_loop")], ignore_index=True)
    both.to_csv(args.out / "closed_loop_decoding.csv", index=False)

    columns = ["win_rate", "crash_rate", "off_target_rate", "fidelity"]
    summary = closed.groupby(["copilot", "decoder"], sort=False)[columns].mean().reset_index()
    per_pilot = closed.pivot_table(index="pilot", columns=["copilot", "decoder"], values="win_rate", sort=False)
    per_pilot.columns = [f"{copilot}, {decoder}" for copilot, decoder in per_pilot.columns]
    errors = opened.pivot_table(index="decoder", columns="group", values="error_at_step_100", sort=False)
    lines = [
        "# The decoded target when the copilot flies: the decoder's biased pilot models, and a decoder that remembers",
        "",
        f"Command: `{command}` (wall time {time.time() - started:.0f} s, one CPU thread)",
        "",
        "Shipped network and member (`SharedControlPolicy.pretrained()`). Closed loop: the 16 test pilots, "
        f"{args.episodes} paired episodes each (seeds {args.seed} + j); `member alone` is alpha = beta = 1 with the "
        "member's own action on overrides, no floor, no budget; `shipped settings` the copilot as shipped; `true "
        "target` the member alone told the target. Open loop: each pilot alone, "
        f"{args.open_loop_episodes} episodes per pilot (seeds {args.seed} + i), mean error at step {STEP} over the "
        "group's pilots (pad half-width 0.2). Fidelity = share of steps executing the pilot's own action.",
        "",
        "## 1. Closed loop: means over the 16 test pilots",
        "",
        markdown_table(summary, index=False, floatfmt=".3f"),
        "",
        "Win rate per pilot:",
        "",
        markdown_table(per_pilot, floatfmt=".2f"),
        "",
        f"## 2. Open loop: mean target error at step {STEP}",
        "",
        markdown_table(errors, floatfmt=".3f"),
        "",
    ]
    (args.out / "closed_loop_decoding.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
