"""A trust setting against the shipped copilot on the test pilots, over several seed sets, with 95% intervals.

``trust.py`` chooses a trust on the tuning pilots and checks it on one seed set of the test pilots (20 episodes per
pilot, where one episode moves a rate by 0.05). This script repeats that check on other seed sets (``--seeds``, each
the first seed of ``--episodes`` paired episodes per pilot) for one trust setting, given on the command line, and
the shipped copilot as it is: the per-pilot targets per seed set and on the rates pooled over the seed sets
(each pilot classed as skilled or weak by its pooled rate alone), and per pilot the pooled win and crash rates with
Wilson 95% intervals. Nothing is chosen here.

"The copilot as shipped" is ``shared_control.shipped_arbitration()``: the shipped network and arbitration without
what the shipped copilot learns from outcomes (the shipped file before it learned from outcomes,
``benchmarks/results/copilot_no_trust.zip``).

Writes ``--name``.{md,csv} under ``--out``.

    python -m experiments.trust_check --beta-c 0.8 --m-c 3 --patience never --lambda-c 0.5 --trusting-cost-memory none
"""

from __future__ import annotations

import argparse
import pathlib
import shlex
import sys
import time

import pandas as pd
import torch as th

from benchmarks.pilot_groups import PILOT_GROUPS, pilots_of
from benchmarks.shared_control import shipped_arbitration, summarise_settings
from experiments.trust import REMEMBERING, TrustSetting, _memory, _patience, remembering, with_trust
from sb3_hrlpc import SharedControlPolicy
from sb3_hrlpc.common.reporting import markdown_table
from sb3_hrlpc.shared_control import evaluate_shared_control
from sb3_hrlpc.shared_control.evaluation import wilson_interval

SHIPPED = "the copilot as shipped"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default=None, help="a copilot file (default: the shipped copilot)")
    parser.add_argument("--beta-c", type=float, required=True, help="the trust's beta_c")
    parser.add_argument("--m-c", type=float, default=0.0, help="the trust's floor m_c")
    parser.add_argument("--patience", type=_patience, default=None, help="the trust's patience ('never': none)")
    parser.add_argument(
        "--probation", type=_patience, default=None, help="the trust's probation: cautious episodes before a trial"
    )
    parser.add_argument("--lambda-c", type=_memory, default=None, help="the trust's cost budget ('none': none)")
    parser.add_argument(
        "--trusting-cost-memory",
        type=_memory,
        default="own",
        help="the budget while trusting: 'own', 'none' or a lambda",
    )
    parser.add_argument(
        "--relax-budget",
        action="store_true",
        help="the trust flies a pilot whose last episode landed without the copilot's cost budget",
    )
    parser.add_argument(
        "--remember-pilots",
        action="store_true",
        help="the copilot's decoder remembers each pilot's kind across its episodes (remember_pilots), every setting",
    )
    parser.add_argument("--groups", nargs="+", default=["volunteers", "surrogates"], choices=sorted(PILOT_GROUPS))
    parser.add_argument("--seeds", type=int, nargs="+", default=[200_000, 300_000, 400_000], help="first seeds")
    parser.add_argument("--episodes", type=int, default=20, help="paired episodes per pilot and seed set")
    parser.add_argument("--name", default="trust_check", help="the result files' name")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path(__file__).parent / "results")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    command = "python -m experiments.trust_check " + shlex.join(sys.argv[1:] if argv is None else argv)
    started = time.time()

    shipped = SharedControlPolicy.load(args.model) if args.model else shipped_arbitration()
    base = remembering(shipped) if args.remember_pilots else shipped
    setting = TrustSetting(args.beta_c, args.m_c, args.patience, args.lambda_c, args.relax_budget, args.probation)
    copilots = {SHIPPED: shipped, **({REMEMBERING: base} if args.remember_pilots else {})}
    copilots[setting.label] = with_trust(base, setting, args.trusting_cost_memory)
    frames, per_seed = [], []
    for seed in args.seeds:
        pilots = pilots_of(args.groups)
        rows = [evaluate_shared_control(base, pilots, args.episodes, seed=seed, modes=("pilot",)).to_frame()]
        rows[0] = rows[0].assign(setting="pilot alone")
        for label, copilot in copilots.items():
            result = evaluate_shared_control(copilot, pilots, args.episodes, seed=seed, modes=("shared",))
            rows.append(result.to_frame().assign(setting=label))
        frame = pd.concat(rows, ignore_index=True).assign(seed=seed)
        frames.append(frame)
        per_seed.append(summarise_settings(frame, list(copilots)).assign(seed=seed))
    rows = pd.concat(frames, ignore_index=True)
    summary_columns = list(per_seed[0].columns.drop("seed"))
    args.out.mkdir(parents=True, exist_ok=True)
    rows.to_csv(args.out / f"{args.name}.csv", index=False)

    pooled = []
    n = args.episodes * len(args.seeds)
    for (pilot, label), group in rows.groupby(["pilot", "setting"], sort=False):
        wins = int(round((group["win_rate"] * args.episodes).sum()))
        crashes = int(round((group["crash_rate"] * args.episodes).sum()))
        win_low, win_high = wilson_interval(wins, n)
        crash_low, crash_high = wilson_interval(crashes, n)
        pooled.append(
            dict(
                pilot=pilot,
                setting=label,
                win=wins / n,
                win_95=f"[{max(0.0, win_low):.2f}, {min(1.0, win_high):.2f}]",
                crash=crashes / n,
                crash_95=f"[{max(0.0, crash_low):.2f}, {min(1.0, crash_high):.2f}]",
                fidelity=group["fidelity"].mean(),
            )
        )
    # The check asks for >= 3 seeds: the targets once more on the pooled rates (mean over the seed sets, which have
    # equal episodes), so that which pilots count as skilled or weak no longer depends on one seed set's luck.
    rates = list(rows.select_dtypes("number").columns.drop("seed"))
    pooled_rates = rows.groupby(["pilot", "setting"], sort=False)[rates].mean().reset_index()
    pooled_targets = summarise_settings(pooled_rates, list(copilots))
    trusting = {"own": "its own cost budget", None: "no cost budget"}.get(
        args.trusting_cost_memory, f"a cost budget of memory {args.trusting_cost_memory}"
    )
    if args.remember_pilots:
        trusting += "; its decoder remembers each pilot's kind across its episodes (`remember_pilots`)"
    lines = [
        "# A trust setting against the shipped copilot, over several seed sets",
        "",
        f"Command: `{command}` ({time.time() - started:.0f} s on one CPU thread)",
        "",
        f"Copilot: {args.model or 'the shipped copilot'} ({base}); the trust: `{setting.label}`, trusting with "
        f"{trusting}. Pilots: {', '.join(args.groups)}; {args.episodes} paired episodes per pilot and seed set "
        f"(seeds s + j), seed sets {', '.join(map(str, args.seeds))}; with the trust each pilot flies its episodes "
        "in order. Targets per pilot (the project's), per seed set: a pilot who lands >= 0.9 alone keeps its win rate "
        "within 0.05 with <= 15% of its steps overridden; a pilot who lands <= 0.3 alone reaches >= 0.85 wins and "
        "<= 0.05 crashes (which pilots count as skilled or weak depends on the seed set). Nothing is chosen here.",
        "",
        "## Per seed set",
        "",
        markdown_table(pd.concat(per_seed)[["seed", *summary_columns]], index=False, floatfmt=".3f"),
        "",
        f"## Targets on the rates pooled over the seed sets ({n} episodes per pilot)",
        "",
        "The same targets, with each pilot classed as skilled or weak by its pooled win rate alone, and every rate the "
        "mean over the seed sets.",
        "",
        markdown_table(pooled_targets[summary_columns], index=False, floatfmt=".3f"),
        "",
        f"## Per pilot, pooled over the seed sets ({n} episodes; Wilson 95% intervals)",
        "",
        markdown_table(pd.DataFrame(pooled), index=False, floatfmt=".2f"),
        "",
    ]
    (args.out / f"{args.name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
