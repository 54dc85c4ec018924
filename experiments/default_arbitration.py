"""Which arbitration ``SharedControlPolicy(model)`` should default to, for a model a user has just trained.

A newly trained model is not the shipped copilot: its Q-values are young, and the paper's rule (override with
``a*``, the best action over all four, whatever the member allows) can fly it out of bounds. This experiment trains
the two models a user reaches first and flies each with candidate arbitrations over the pilots:

- ``readme``: the README's training example, shortened as the README says (``compile_loss=False,
  gradient_steps=8``, ``--readme-steps`` env steps);
- ``demo``: what ``hrlpc demo`` trains (the graded family of the first five pilots, the loose-member options, the
  tuned learner settings, ``--demo-steps`` env steps, seed 0).

Candidates (alpha, beta, override action, Omega actions, Q-range floor m, cost budget lambda): the paper's rule at
(0.6, 0.3) (``hrlpc demo``'s thresholds before this experiment) and (0.6, 0.6), each with the member's own action as
override, the shipped copilot's floor and budget with either override, and the member's own constraint as Omega.

**The rule, written before the runs:** a candidate qualifies when, for both models, shared control does not lower
the volunteers' mean win rate below their mean alone (the paired episodes of ``evaluate_shared_control``). Among
those, the highest mean over both models and all tuning pilots (volunteers and the literature's surrogates) of
win - crash + fidelity. If none qualifies, the one whose worst model loses least win rate. The outside designs
``held_out`` (Gymnasium's heuristic and its variants) are reported as a check, not used in the choice.

Writes ``default_arbitration.{md,csv}`` under ``--out`` and caches the two models there.

    python -m experiments.default_arbitration --episodes 10
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import shlex
import sys
import time

import gymnasium as gym
import pandas as pd
import torch as th

import sb3_hrlpc  # noqa: F401  (registers the env)
from benchmarks.pilot_groups import pilots_of
from sb3_hrlpc import HRLPC, SharedControlPolicy
from sb3_hrlpc.cli.common import LOOSE_MEMBER_OPTIONS, make_training_env
from sb3_hrlpc.common.reporting import markdown_table
from sb3_hrlpc.constraints import graded_constraint_family
from sb3_hrlpc.envs import HumanFeedback
from sb3_hrlpc.hrlpc.learner_settings import learner_settings
from sb3_hrlpc.pilots import pilot_population
from sb3_hrlpc.shared_control import evaluate_shared_control
from sb3_hrlpc.shared_control.intent import default_intent_decoder


@dataclasses.dataclass(frozen=True)
class Candidate:
    """One arbitration: the thresholds and the options of :class:`~sb3_hrlpc.SharedControlPolicy`."""

    alpha: float
    beta: float
    override_action: str = "best"
    arbitration_actions: str = "all"
    min_q_range: float = 0.0
    cost_memory: float | None = None

    @property
    def label(self) -> str:
        memory = "none" if self.cost_memory is None else f"{self.cost_memory:g}"
        return (
            f"a={self.alpha:g} b={self.beta:g} {self.override_action}/{self.arbitration_actions} "
            f"m={self.min_q_range:g} lambda={memory}"
        )

    def build(self, model: HRLPC) -> SharedControlPolicy:
        return SharedControlPolicy(
            model,
            alpha=self.alpha,
            beta=self.beta,
            intent=default_intent_decoder(),
            override_action=self.override_action,
            arbitration_actions=self.arbitration_actions,
            min_q_range=self.min_q_range,
            cost_memory=self.cost_memory,
        )


CANDIDATES = [
    Candidate(0.6, 0.3),
    Candidate(0.6, 0.6),
    Candidate(0.6, 0.3, override_action="member"),
    Candidate(0.6, 0.6, override_action="member"),
    Candidate(0.6, 0.6, min_q_range=8.0, cost_memory=0.5),
    Candidate(0.6, 0.6, override_action="member", min_q_range=8.0, cost_memory=0.5),
    Candidate(0.6, 0.3, override_action="member", arbitration_actions="constraint"),
    Candidate(0.6, 0.6, override_action="member", arbitration_actions="constraint", min_q_range=8.0, cost_memory=0.5),
]


def train_readme_model(steps: int, path: pathlib.Path) -> HRLPC:
    """The README's training example, shortened as it says."""
    if path.exists():
        return HRLPC.load(path)
    env = HumanFeedback(gym.make("sb3_hrlpc/LunarLanderTarget-v0"))
    model = HRLPC(
        "MlpPolicy",
        env,
        graded_constraint_family(pilot_population()[:5]),
        compile_loss=False,
        gradient_steps=8,
        seed=0,
        **LOOSE_MEMBER_OPTIONS,
    ).learn(steps)
    model.save(path)
    return model


def train_demo_model(steps: int, path: pathlib.Path) -> HRLPC:
    """What ``hrlpc demo`` trains (seed 0)."""
    if path.exists():
        return HRLPC.load(path)
    model = HRLPC(
        "MlpPolicy",
        make_training_env(0),
        constraints=graded_constraint_family(pilot_population()[:5]),
        seed=0,
        **LOOSE_MEMBER_OPTIONS,
        **learner_settings("tuned"),
    ).learn(steps)
    model.save(path)
    return model


def choose(summary: pd.DataFrame) -> str:
    """The rule of the module's docstring, on ``summary`` (one row per model and candidate)."""
    volunteers = summary[summary["group"] == "volunteers"]
    loss = volunteers.groupby("candidate")["win_change"].min()  # the worst model's change of the volunteers' win
    qualified = loss[loss >= 0].index
    if len(qualified) == 0:
        return str(loss.idxmax())
    tuning = summary[summary["group"].isin(["volunteers", "surrogates"])]
    score = tuning.groupby("candidate")["score"].mean()
    return str(score.loc[qualified].idxmax())


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=10, help="episodes per pilot and mode (the demo's 10)")
    parser.add_argument("--readme-steps", type=int, default=5000)
    parser.add_argument("--demo-steps", type=int, default=20_000)
    parser.add_argument("--seed", type=int, default=10_000, help="first evaluation seed (the demo's: seed + 10000)")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path(__file__).parent / "results")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    command = "python -m experiments.default_arbitration " + shlex.join(sys.argv[1:] if argv is None else argv)
    started = time.time()
    args.out.mkdir(parents=True, exist_ok=True)
    models = {
        "readme": train_readme_model(args.readme_steps, args.out / "default_arbitration_readme.zip"),
        "demo": train_demo_model(args.demo_steps, args.out / "default_arbitration_demo.zip"),
    }
    groups = ["volunteers", "surrogates", "held_out"]
    rows = []
    for model_name, model in models.items():
        alone = {}
        for group in groups:
            frame = evaluate_shared_control(
                CANDIDATES[0].build(model), pilots_of([group]), args.episodes, seed=args.seed, modes=("pilot",)
            ).to_frame()
            alone[group] = frame[["win_rate", "crash_rate"]].mean()
        for candidate in CANDIDATES:
            for group in groups:
                frame = evaluate_shared_control(
                    candidate.build(model), pilots_of([group]), args.episodes, seed=args.seed, modes=("shared",)
                ).to_frame()
                mean = frame[["win_rate", "crash_rate", "out_of_bounds_rate", "fidelity"]].mean()
                rows.append(
                    dict(
                        model=model_name,
                        candidate=candidate.label,
                        group=group,
                        alone_win=alone[group]["win_rate"],
                        shared_win=mean["win_rate"],
                        win_change=mean["win_rate"] - alone[group]["win_rate"],
                        crash=mean["crash_rate"],
                        out_of_bounds=mean["out_of_bounds_rate"],
                        fidelity=mean["fidelity"],
                        score=mean["win_rate"] - mean["crash_rate"] + mean["fidelity"],
                    )
                )
            print(f"{model_name} {candidate.label} done ({time.time() - started:.0f} s)", flush=True)
    summary = pd.DataFrame(rows)
    summary.to_csv(args.out / "default_arbitration.csv", index=False)
    chosen = choose(summary)
    lines = [
        "# The default arbitration for a newly trained model",
        "",
        f"Command: `{command}` (wall time {time.time() - started:.0f} s, one CPU thread)",
        "",
        f"{args.episodes} episodes per pilot and mode, seeds {args.seed} + j, paired. Models: `readme` "
        f"({args.readme_steps} steps, the README's shortened example), `demo` ({args.demo_steps} steps, what "
        "`hrlpc demo` trains). Rule (module docstring): shared control must not lower the volunteers' mean win for "
        "either model; then the highest win - crash + fidelity over volunteers and surrogates. `held_out` is a check.",
        "",
        f"**Chosen: {chosen}**",
        "",
    ]
    for group in groups:
        part = summary[summary["group"] == group].pivot(
            index="candidate", columns="model", values=["shared_win", "crash", "fidelity"]
        )
        part.columns = [f"{value} ({model})" for value, model in part.columns]
        alone_wins = summary[summary["group"] == group]["alone_win"]  # the pilots alone: the same for every model
        lines += [
            f"## {group} (mean win alone {alone_wins.iloc[0]:.3f}; shared below)",
            "",
            markdown_table(part.reset_index(), index=False, floatfmt=".3f"),
            "",
        ]
    (args.out / "default_arbitration.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
