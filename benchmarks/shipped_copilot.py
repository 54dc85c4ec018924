"""Build the copilot shipped with the package from a trained HRLPC model, and measure it.

Takes the model ``benchmarks/train_copilot.py`` trains, makes ``SharedControlPolicy(model, alpha, beta, member,
arbitration_actions="all")`` with the default intent decoder, saves it in the pickle-free copilot format to
``sb3_hrlpc/data/copilot.zip`` (what ``SharedControlPolicy.pretrained()`` loads), loads it back from that file and
evaluates the loaded copilot with the 12 volunteers and the literature's surrogates: each pilot alone, the agent
alone and shared control, with win, crash and fidelity. Writes ``shipped_copilot.md``/``.csv`` under ``--out``.

    python -m benchmarks.shipped_copilot --model benchmarks/results/models/copilot_hrlpc.zip --episodes 15
    python -m benchmarks.shipped_copilot --from-copilot sb3_hrlpc/data/copilot.zip --min-q-range 8 --cost-memory 0.5
"""

from __future__ import annotations

import argparse
import pathlib
import shlex
import sys
import time

import torch as th

from benchmarks.pilot_groups import surrogate_pilots
from sb3_hrlpc import HRLPC, SharedControlPolicy
from sb3_hrlpc.common.reporting import markdown_table
from sb3_hrlpc.pilots import volunteer_population
from sb3_hrlpc.shared_control import OutcomeTrust, default_intent_decoder, evaluate_shared_control
from sb3_hrlpc.shared_control.intent import gain_tolerant_intent_decoder, remembering_pilots

PACKAGE_FILE = pathlib.Path(__file__).resolve().parents[1] / "sb3_hrlpc" / "data" / "copilot.zip"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default="benchmarks/results/models/copilot_hrlpc.zip")
    parser.add_argument(
        "--from-copilot",
        type=pathlib.Path,
        default=None,
        help="rebuild from this copilot file (its network, member and decoder) instead of --model",
    )
    parser.add_argument("--min-q-range", type=float, default=0.0, help="the arbitration's Q-range floor m")
    parser.add_argument("--cost-memory", type=float, default=None, help="the cost budget's lambda (default: no budget)")
    parser.add_argument(
        "--override-action", default="best", choices=["best", "member"], help="executed when the human is overridden"
    )
    parser.add_argument(
        "--trust-beta", type=float, default=None, help="an OutcomeTrust with this beta_c (default: no trust)"
    )
    parser.add_argument("--trust-min-q-range", type=float, default=0.0, help="the trust's floor m_c")
    parser.add_argument("--trust-patience", type=int, default=None, help="the trust's patience (default: never)")
    parser.add_argument("--trust-cost-memory", type=float, default=None, help="the trust's lambda_c (default: none)")
    parser.add_argument(
        "--trust-relax-budget", action="store_true", help="the trust flies proven pilots without the cost budget"
    )
    parser.add_argument(
        "--remember-pilots", action="store_true", help="the Bayesian decoder remembers each pilot's kind (outcomes)"
    )
    parser.add_argument(
        "--decoder",
        choices=["default", "gain-tolerant"],
        default=None,
        help="the intent decoder: default_intent_decoder() or gain_tolerant_intent_decoder() (default: the "
        "--from-copilot file's decoder, else default_intent_decoder())",
    )
    parser.add_argument("--member", default="pilot_02_noisy~0.25", help="the assisting member")
    parser.add_argument("--alpha", type=float, default=0.6)
    parser.add_argument("--beta", type=float, default=0.6)
    parser.add_argument("--episodes", type=int, default=15, help="episodes per pilot and mode (default: 15)")
    parser.add_argument("--seed", type=int, default=300_000)
    parser.add_argument("--file", type=pathlib.Path, default=PACKAGE_FILE, help="where the copilot is written")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path(__file__).parent / "results")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    command = "python -m benchmarks.shipped_copilot " + shlex.join(sys.argv[1:] if argv is None else argv)
    started = time.time()
    if args.from_copilot is not None:  # the same network, new settings (no retraining)
        source = SharedControlPolicy.load(args.from_copilot)
        model, args.member, args.model = source.model, source.member, str(args.from_copilot)
        intent = source.intent
    else:
        model = HRLPC.load(args.model, device="cpu")
        intent = default_intent_decoder()
    if args.decoder is not None:
        intent = {"default": default_intent_decoder, "gain-tolerant": gain_tolerant_intent_decoder}[args.decoder]()
    if args.remember_pilots:
        intent = remembering_pilots(intent)
    copilot = SharedControlPolicy(
        model,
        args.alpha,
        args.beta,
        intent=intent,
        member=args.member,
        arbitration_actions="all",
        min_q_range=args.min_q_range,
        override_action=args.override_action,
        cost_memory=args.cost_memory,
        trust=None
        if args.trust_beta is None
        else OutcomeTrust(
            args.trust_beta,
            args.trust_min_q_range,
            args.trust_patience,
            args.trust_cost_memory,
            relax_budget=args.trust_relax_budget,
        ),
    )
    steps = getattr(model, "num_timesteps", "80257 (the model of train_copilot.md)")
    path = copilot.save(args.file)
    loaded = SharedControlPolicy.load(path)
    frame = evaluate_shared_control(
        loaded, volunteer_population() + surrogate_pilots(), args.episodes, seed=args.seed
    ).to_frame()
    args.out.mkdir(parents=True, exist_ok=True)
    frame.to_csv(args.out / "shipped_copilot.csv", index=False)
    summary = frame.groupby("mode", sort=False)[["win_rate", "crash_rate", "timeout_rate", "fidelity"]].mean()
    per_pilot = frame.pivot_table(index="pilot", columns="mode", values=["win_rate", "fidelity"], sort=False)
    per_pilot.columns = [f"{metric} {mode}" for metric, mode in per_pilot.columns]
    lines = [
        "# The shipped copilot (`sb3_hrlpc/data/copilot.zip`)",
        "",
        f"Command: `{command}`",
        "",
        f"Model `{args.model}` ({steps} training steps, "
        f"`benchmarks/results/train_copilot.md`), member `{args.member}`, alpha {args.alpha}, beta {args.beta}, "
        f"Q-range floor m = {args.min_q_range:g}, cost budget lambda = {args.cost_memory}, override action "
        f"`{args.override_action}` (`arbitration_options.md`), trust {copilot.trust}, Omega over all actions, "
        f"decoder `{copilot.intent!r}`. "
        f"File: {path.stat().st_size / 1024:.0f} kB, evaluated as loaded back from it. {args.episodes} episodes per "
        f"pilot and mode (seeds {args.seed} + j). Success = `landed`; fidelity = share of steps executing the "
        f"pilot's own action. Wall time {time.time() - started:.0f} s.",
        "",
        "## Mean over the 16 pilots",
        "",
        markdown_table(summary),
        "",
        "## Per pilot",
        "",
        markdown_table(per_pilot, floatfmt=".2f"),
    ]
    (args.out / "shipped_copilot.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
