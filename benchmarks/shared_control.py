"""Shared control with the 12 simulated volunteers and the literature's surrogate pilots, with a trained HRLPC.

Loads an HRLPC model (``benchmarks/train_copilot.py`` makes it) and evaluates, on the same seeded episodes for every
pilot:

- the pilot alone and the agent alone (target known);
- HRLPC's two-threshold arbitration (``--alpha``/``--beta``, default intent decoder) with the ``Omega`` sets over
  the assisting member's constraint, over the active members' union ("supported") and over all four actions;
- the Reddy et al. (2018) arbitration on the same member and decoder, the baseline shared controller.

The pilots are the 12 volunteers of ``volunteer_population()`` and the surrogate pilots of the literature built on
the expert: laggy (repeats its previous action) with probability 0.85 (Yoneda et al. 2023) and 0.8 (Reddy et al.
2018), noisy (a uniformly random action) with probability 0.3 (Yoneda) and 0.15 (Reddy). Success is the env's
``landed`` outcome: at rest or both legs down inside the pad (Yoneda's definition is close; Reddy counted a timeout
over the pad, which is not counted here). Fidelity is the share of steps on which the pilot's own action is
executed; every table shows it beside win and crash rates, and the project's targets are checked per pilot.

Writes ``shared_control.{md,csv,png}`` under ``--out`` with the command that made them.

    python -m benchmarks.shared_control --model benchmarks/results/models/copilot_hrlpc.zip --episodes 20
    python -m benchmarks.shared_control --alpha 0.6 --beta 0.6 --min-q-range 0 5   # the shipped copilot
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

import pandas as pd
import torch as th
from tqdm import tqdm

import sb3_hrlpc  # noqa: F401
from benchmarks.pilot_groups import PILOT_GROUPS, surrogate_pilots
from sb3_hrlpc import HRLPC, SharedControlPolicy
from sb3_hrlpc.common.reporting import markdown_table
from sb3_hrlpc.pilots import volunteer_population
from sb3_hrlpc.shared_control import default_intent_decoder, evaluate_shared_control
from sb3_hrlpc.shared_control.copilot_file import is_copilot_file
from sb3_hrlpc.shared_control.evaluation import plot_rates
from sb3_hrlpc.shared_control.intent import remembering_pilots


def shipped_arbitration(**overrides) -> SharedControlPolicy:
    """The shipped copilot's network, member and arbitration without what it learns from outcomes (no trust, the
    default decoder): the copilot the benchmarks ran with before the shipped copilot learned from outcomes,
    ``benchmarks/results/copilot_no_trust.zip``. The
    benchmarks that measure arbitration and trust options start from it, so their commands give their committed
    numbers.

    :param overrides: settings of :meth:`SharedControlPolicy.load` to replace (``alpha``, ``min_q_range``, ...)
    """
    return SharedControlPolicy.pretrained(**{"trust": None, "intent": default_intent_decoder(), **overrides})


def shipped_with_default_decoder(**overrides) -> SharedControlPolicy:
    """The shipped copilot with its decoder pinned: ``default_intent_decoder()`` remembering pilots, what
    ``sb3_hrlpc/data/copilot.zip`` holds since it learns from outcomes. The benchmarks that compare a decoder with
    "the shipped decoder" start from it, so that their commands keep giving their committed numbers if the shipped
    file's decoder ever changes.

    :param overrides: settings of :meth:`SharedControlPolicy.load` to replace
    """
    return SharedControlPolicy.pretrained(**{"intent": remembering_pilots(default_intent_decoder()), **overrides})


def target_checks(rows: pd.DataFrame, setting: str) -> pd.DataFrame:
    """The project's shared-control targets, per pilot, for one setting."""
    alone = rows[rows["setting"] == "pilot alone"].set_index("pilot")
    shared = rows[rows["setting"] == setting].set_index("pilot")
    checks = []
    for pilot, row in shared.iterrows():
        solo = alone.loc[pilot]
        if solo["win_rate"] >= 0.9:
            kind = "skilled (>= 0.9 alone)"
            ok = row["win_rate"] >= solo["win_rate"] - 0.05 and row["override_rate"] <= 0.15
            rule = "win >= alone - 0.05 and override <= 0.15"
        elif solo["win_rate"] <= 0.3:
            kind = "weak (<= 0.3 alone)"
            ok = row["win_rate"] >= 0.85 and row["crash_rate"] <= 0.05
            rule = "win >= 0.85 and crash <= 0.05"
        else:
            continue
        checks.append(
            dict(
                pilot=pilot,
                kind=kind,
                alone=solo["win_rate"],
                shared=row["win_rate"],
                crash=row["crash_rate"],
                fidelity=row["fidelity"],
                target=rule,
                met=bool(ok),
            )
        )
    return pd.DataFrame(checks)


def target_sections(rows: pd.DataFrame, settings: list[str], heading: str = "##") -> list[str]:
    """Markdown lines: for each setting, how many pilots meet the targets and the per-pilot table."""
    lines = []
    for setting in settings:
        checks = target_checks(rows, setting)
        if checks.empty:
            continue
        lines += [
            f"{heading} Targets, {setting}: {int(checks['met'].sum())} of {len(checks)} pilots met",
            "",
            markdown_table(checks, index=False, floatfmt=".2f"),
            "",
        ]
    return lines


def evaluate_settings(
    base: SharedControlPolicy,
    policies: dict[str, SharedControlPolicy],
    pilots: list,
    episodes: int,
    seed: int,
    desc: str,
) -> pd.DataFrame:
    """Per-pilot rows of the pilots alone (setting ``"pilot alone"``) and of shared control with each labelled policy,
    on paired episodes (episode j of every pilot and setting uses seed ``seed + j``)."""
    alone = evaluate_shared_control(base, pilots, episodes, seed=seed, modes=("pilot",)).to_frame()
    frames = [alone.assign(setting="pilot alone")]
    for label, policy in tqdm(policies.items(), desc=desc):
        frame = evaluate_shared_control(policy, pilots, episodes, seed=seed, modes=("shared",)).to_frame()
        frames.append(frame.assign(setting=label))
    return pd.concat(frames, ignore_index=True)


def summarise_settings(rows: pd.DataFrame, labels: list[str]) -> pd.DataFrame:
    """Per setting: how many pilots meet the targets, and the mean win, crash and fidelity over the pilots."""
    table = []
    for label in labels:
        shared = rows[rows["setting"] == label]
        checks = target_checks(rows, label)
        table.append(
            dict(
                setting=label,
                targets_met=int(checks["met"].sum()),
                targets_of=len(checks),
                win_rate=shared["win_rate"].mean(),
                crash_rate=shared["crash_rate"].mean(),
                fidelity=shared["fidelity"].mean(),
                unmet=", ".join(checks.loc[~checks["met"], "pilot"]),
            )
        )
    return pd.DataFrame(table)


def add_tuning_test_arguments(parser: argparse.ArgumentParser, episodes: int, name: str) -> None:
    """The arguments of the benchmarks that choose on the tuning pilots and check on the test pilots.

    :param parser: the benchmark's parser
    :param episodes: the default of ``--episodes`` (per tuning pilot and setting)
    :param name: the default of ``--name`` (the result files' name)
    """
    parser.add_argument("--model", default=None, help="a copilot file (default: the shipped copilot)")
    parser.add_argument("--episodes", type=int, default=episodes, help="episodes per tuning pilot and setting")
    parser.add_argument("--test-episodes", type=int, default=20, help="episodes per test pilot and setting")
    parser.add_argument("--seed", type=int, default=900_000, help="first episode seed on the tuning pilots")
    parser.add_argument("--test-seed", type=int, default=100_000, help="first episode seed on the test pilots")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path(__file__).parent / "results")
    parser.add_argument(
        "--tuning-groups", nargs="+", default=["knowledge"], choices=sorted(PILOT_GROUPS), help="pilots to choose on"
    )
    parser.add_argument(
        "--test-groups",
        nargs="+",
        default=["volunteers", "surrogates"],
        choices=sorted(PILOT_GROUPS),
        help="pilots to check on",
    )
    parser.add_argument("--name", default=name, help="the result files' name")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--model",
        default=None,
        help="a trained HRLPC (.zip from train_copilot.py) or a copilot file (default: the shipped copilot)",
    )
    parser.add_argument("--member", default=None, help="the assisting member (default: the best active one)")
    parser.add_argument("--episodes", type=int, default=20, help="episodes per pilot and setting (default: 20)")
    parser.add_argument("--alpha", type=float, default=0.6)
    parser.add_argument("--beta", type=float, default=0.3)
    parser.add_argument("--reddy-alpha", type=float, default=0.6, help="alpha of Reddy's rule (its own meaning)")
    parser.add_argument(
        "--over", nargs="+", default=None, help="Omega's action sets (default: all three; a copilot file: all)"
    )
    parser.add_argument(
        "--min-q-range",
        type=float,
        nargs="+",
        default=[0.0],
        help="Q-range floors m of the HRLPC arbitration, one setting each (default: 0, the paper's rule)",
    )
    parser.add_argument("--seed", type=int, default=100_000)
    parser.add_argument("--out", default="benchmarks/results")
    parser.add_argument("--name", default="shared_control", help="file stem of the results")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    started = time.time()
    copilot_file = args.model is None or is_copilot_file(args.model)
    if copilot_file:  # the network of one member: Omega over its constraint or over all actions only
        saved = SharedControlPolicy.load(args.model) if args.model else shipped_arbitration()
        model, member, members = saved.model, saved.member, None
        args.model = args.model or "sb3_hrlpc/data/copilot.zip (shipped)"
    else:
        model = HRLPC.load(args.model)
        member = args.member or model.best_member().name
        members = model
    over_sets = args.over or (["all"] if copilot_file else ["constraint", "supported", "all"])
    pilots = volunteer_population() + surrogate_pilots()

    def run(policy: SharedControlPolicy, modes: tuple[str, ...], setting: str | None) -> pd.DataFrame:
        frame = evaluate_shared_control(policy, pilots, args.episodes, seed=args.seed, modes=modes).to_frame()
        frame["setting"] = setting if setting else frame["mode"].map({"pilot": "pilot alone", "agent": "agent alone"})
        return frame

    frames = []
    settings = [(over, m) for over in over_sets for m in args.min_q_range]
    for i, (over, m) in enumerate(settings):
        policy = SharedControlPolicy(
            model,
            args.alpha,
            args.beta,
            intent=default_intent_decoder(),
            member=member,
            arbitration_actions=over,
            min_q_range=m,
        )
        modes = ("pilot", "agent", "shared") if i == 0 else ("shared",)
        frame = run(policy, modes, None)
        floor = f" m={m:g}" if len(args.min_q_range) > 1 or m else ""
        frame.loc[frame["mode"] == "shared", "setting"] = f"hrlpc a={args.alpha} b={args.beta} over {over}{floor}"
        frames.append(frame)
    reddy = SharedControlPolicy(
        model,
        args.reddy_alpha,
        0.0,
        intent=default_intent_decoder(),
        member=member,
        rule="reddy",
        arbitration_actions="all",
    )
    frames.append(run(reddy, ("shared",), f"reddy a={args.reddy_alpha} over all"))
    rows = pd.concat(frames, ignore_index=True)
    rows["member"] = member
    rows.to_csv(out / f"{args.name}.csv", index=False)
    plot_rates(rows, out / f"{args.name}.png", group="setting")

    summary = rows.groupby("setting", sort=False).agg(
        win_mean=("win_rate", "mean"),
        crash_mean=("crash_rate", "mean"),
        timeout_mean=("timeout_rate", "mean"),
        fidelity_mean=("fidelity", "mean"),
        override_mean=("override_rate", "mean"),
    )
    per_pilot = rows.pivot_table(index="pilot", columns="setting", values="win_rate", sort=False)
    fidelity = rows.pivot_table(index="pilot", columns="setting", values="fidelity", sort=False)
    command = " ".join(["python", "-m", "benchmarks.shared_control", *(argv if argv is not None else sys.argv[1:])])
    allowed = members.mean_allowed_actions() if members is not None else None
    lines = [
        "# Shared control with the 12 volunteers and the literature's surrogate pilots",
        "",
        f"Command: `{command}`",
        "",
        f"Model `{args.model}`: {len(model.members)} members, {model.num_timesteps} training steps; assisting member "
        f"`{member}` (allows {allowed[model.member_index(member)]:.2f} actions on average on replay states). "
        f"Q-range floors m: {args.min_q_range} (0 = the paper's rule)."
        if allowed is not None
        else f"Model `{args.model}`, assisting member `{member}`. Q-range floors m: {args.min_q_range} (0 = the "
        "paper's rule).",
        f"Evaluation: {args.episodes} episodes per pilot and setting, episode j with seed {args.seed} + j for every "
        "pilot and setting (paired). Intent decoder: `default_intent_decoder()`. Success = `landed` (at rest or both "
        "legs down inside the pad). Fidelity = share of steps on which the pilot's own action is executed "
        "(1 - override for shared control; for the agent alone, how often it happens to do what the pilot proposes).",
        "Surrogates: laggy 0.85 and noisy 0.3 as Yoneda et al. 2023; laggy 0.8 and noisy 0.15 as Reddy et al. 2018, "
        "each on the default expert.",
        "",
        "## Mean over pilots",
        "",
        markdown_table(summary),
        "",
    ]
    shared_settings = [s for s in rows["setting"].unique() if s not in ("pilot alone", "agent alone")]
    lines += target_sections(rows, shared_settings)
    lines += [
        "## Win rate per pilot",
        "",
        markdown_table(per_pilot, floatfmt=".2f"),
        "",
        "## Fidelity per pilot",
        "",
        markdown_table(fidelity, floatfmt=".2f"),
        "",
        f"Full rows (crash, timeout, off-target, steps, return, Wilson intervals): `{args.name}.csv`. "
        f"Wall time {time.time() - started:.0f} s.",
    ]
    (out / f"{args.name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
