"""Env steps per second of HRLPC with K = 1, 4 and 11 members beside sb3_contrib.QRDQN, in one run.

Identical hyperparameters for every algorithm: ``benchmarks/settings.py``'s default learner settings (tuned:
128x128 networks, ``n_quantiles=25``, batch 64; results made before them used the paper's, learning rate 1e-4,
target every 4 steps), ``train_freq=(1, "episode")`` with ``gradient_steps=-1`` (HRLPC's default: one gradient
step per env step, done after each episode), the same ``learning_starts`` and exploration schedule. HRLPC's
members are ``Unconstrained`` plus nested rule constraints (cheap masks), so the numbers measure the algorithm,
not the cost of a constraint. Warm-up (``learning_starts`` random steps) and one short update (which triggers
``torch.compile`` of the loss in HRLPC) are excluded from the timed part; the timed part is ``--steps`` env steps of
learning.

Every configuration (algorithm x torch thread count) runs once per round, the rounds interleaved, so that a slow
moment of a shared machine hits all of them alike. A ratio to QRDQN is the median over rounds of the ratio within
the round (paired), beside QRDQN at the same thread count. The summary also puts each algorithm at its own best
thread count against QRDQN at its best: on a small network QRDQN gains nothing from a second thread, the batched
ensemble does.

Usage::

    python -m benchmarks.speed --steps 1500 --rounds 5 --threads 1 2

writes ``benchmarks/results/speed.csv`` and ``benchmarks/results/speed.md``.
"""

from __future__ import annotations

import argparse
import csv
import os
import platform
import shlex
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
from sb3_contrib import QRDQN

import sb3_hrlpc  # noqa: F401  (registers the envs)
from benchmarks.settings import describe, hrlpc_kwargs, qrdqn_kwargs
from sb3_hrlpc.cli.common import LOOSE_MEMBER_OPTIONS
from sb3_hrlpc.constraints.base import RuleConstraint, Unconstrained
from sb3_hrlpc.hrlpc import HRLPC

RESULTS = Path(__file__).resolve().parent / "results"


def make_env() -> tuple[gym.Env, str]:
    """The target lander if the package provides it, else LunarLander-v3."""
    try:
        return gym.make("sb3_hrlpc/LunarLanderTarget-v0"), "sb3_hrlpc/LunarLanderTarget-v0"
    except Exception:  # the env is not there yet
        return gym.make("LunarLander-v3"), "LunarLander-v3"


class NoMainEngineWhenRising:
    """Rule: the main engine (action 2) is forbidden while the vertical speed exceeds ``threshold``."""

    def __init__(self, threshold: float) -> None:
        self.threshold = threshold

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        masks = np.ones((len(obs), 4), dtype=bool)
        masks[:, 2] = obs[:, 3] <= self.threshold
        return masks


def constraints(k: int) -> list:
    """``Unconstrained`` plus ``k - 1`` nested rule constraints."""
    rules = [
        RuleConstraint(NoMainEngineWhenRising(0.5 - 0.1 * i), name=f"no_main_rising_{i}", n_actions=4)
        for i in range(k - 1)
    ]
    return [Unconstrained(4), *rules]


def build(name: str, args: argparse.Namespace, learner: str = "tuned"):
    """``name`` (``"QRDQN"`` or ``"HRLPC K=k"``) with the named learner settings (``"tuned"`` or ``"paper"``)."""
    env, _ = make_env()
    run = {"learning_starts": args.learning_starts, "seed": 0}
    if name == "QRDQN":
        return QRDQN("MlpPolicy", env, **{**qrdqn_kwargs(learner), **run})
    k = int(name.split("K=")[1])
    kwargs = {**hrlpc_kwargs(learner), **run}
    if args.loose_member_options:  # what hrlpc train and the shipped copilot use
        kwargs.update(LOOSE_MEMBER_OPTIONS)
    return HRLPC("MlpPolicy", env, constraints(k), **kwargs)


def time_one(name: str, args: argparse.Namespace, learner: str = "tuned") -> float:
    """Env steps per second of ``name`` during ``args.steps`` steps of learning."""
    model = build(name, args, learner)
    model.learn(args.learning_starts)  # warm-up: random (allowed) actions, no update
    model.train(gradient_steps=5, batch_size=64)  # first update (compiles HRLPC's loss), not timed
    start_steps = model.num_timesteps
    t0 = time.perf_counter()
    model.learn(args.learning_starts + args.steps, reset_num_timesteps=False)
    elapsed = time.perf_counter() - t0
    return (model.num_timesteps - start_steps) / elapsed


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=1500, help="timed env steps of learning per configuration")
    parser.add_argument("--learning-starts", type=int, default=1000, help="untimed warm-up steps")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved repetitions (medians reported)")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch thread counts to measure")
    parser.add_argument("--members", type=int, nargs="+", default=[1, 4, 11], help="HRLPC member counts K")
    parser.add_argument("--out", default="speed", help="file stem under benchmarks/results/")
    parser.add_argument(
        "--loose-member-options",
        action="store_true",
        help="HRLPC with min_explore_share=0.5, bootstrap='supported', conservative_weight=1.0 (hrlpc train's)",
    )
    parser.add_argument(
        "--learners",
        nargs="+",
        choices=["tuned", "paper"],
        default=["tuned"],
        help="learner settings to measure (sb3_hrlpc.hrlpc.learner_settings); with two, every configuration runs "
        "with each, and the summary gives the paired ratio tuned / paper",
    )
    args = parser.parse_args(argv)
    base_names = ["QRDQN"] + [f"HRLPC K={k}" for k in args.members]
    tag = len(args.learners) > 1  # names carry the learner only when several are measured
    names = [f"{n} ({learner})" if tag else n for learner in args.learners for n in base_names]
    learner_of = {f"{n} ({learner})" if tag else n: learner for learner in args.learners for n in base_names}
    configs = [(n, t) for t in args.threads for n in names]
    _, env_id = make_env()
    runs: dict[tuple[str, int], list[float]] = {c: [] for c in configs}
    for r in range(args.rounds):
        for name, threads in configs:
            th.set_num_threads(threads)
            sps = time_one(name.split(" (")[0], args, learner_of[name])
            runs[(name, threads)].append(sps)
            print(f"round {r + 1}/{args.rounds}  {name:20s} {threads} thread(s) {sps:8.1f} env steps/s", flush=True)

    def qrdqn_of(name: str) -> str:
        return f"QRDQN ({learner_of[name]})" if tag else "QRDQN"

    def paired_ratio(a: tuple[str, int], b: tuple[str, int]) -> float:
        return float(np.median(np.array(runs[a]) / np.array(runs[b])))

    rows = []
    for name, threads in configs:
        values = runs[(name, threads)]
        rows.append(
            dict(
                algorithm=name,
                learner=learner_of[name],
                members=1 if name.startswith("QRDQN") else int(name.split("K=")[1].split(" ")[0]),
                threads=threads,
                steps_per_s_median=round(float(np.median(values)), 1),
                steps_per_s_runs=" ".join(f"{v:.1f}" for v in values),
                ratio_to_qrdqn_same_threads=round(paired_ratio((name, threads), (qrdqn_of(name), threads)), 3),
            )
        )

    def best(name: str) -> int:
        return max(args.threads, key=lambda t: np.median(runs[(name, t)]))

    summary = []
    for name in names:
        if name.startswith("QRDQN"):
            continue
        t, q = best(name), qrdqn_of(name)
        q_best = best(q)
        summary.append(
            f"- {name}: best at {t} thread(s), {np.median(runs[(name, t)]):.1f} env steps/s; against {q} at its "
            f"best ({q_best} thread(s), {np.median(runs[(q, q_best)]):.1f}): "
            f"**{paired_ratio((name, t), (q, q_best)):.2f}x**"
        )
    if tag and {"tuned", "paper"} <= set(args.learners):
        for base in base_names:
            for t in args.threads:
                ratio = paired_ratio((f"{base} (tuned)", t), (f"{base} (paper)", t))
                summary.append(f"- {base}, {t} thread(s): tuned / paper settings, paired: **{ratio:.2f}x**")
    command = "python -m benchmarks.speed " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
    RESULTS.mkdir(parents=True, exist_ok=True)
    with open(RESULTS / f"{args.out}.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    lines = [
        "# HRLPC speed beside QR-DQN",
        "",
        f"Command: `{command.strip()}`",
        "",
        f"Env `{env_id}`; {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"torch {th.__version__}. "
        f"Identical hyperparameters within a learner's settings ({', '.join(args.learners)}; "
        f"{'; '.join(describe(learner) for learner in args.learners)}), "
        f"learning_starts={args.learning_starts} (untimed). Timed: {args.steps} env steps of learning per run, "
        f"{args.rounds} interleaved rounds. HRLPC members: Unconstrained + nested rule constraints"
        + (
            "; HRLPC with the loose-member options (floor 0.5, supported bootstrap, conservative term 1.0). "
            if args.loose_member_options
            else ". "
        )
        + "Ratio: median over rounds of the within-round ratio to QRDQN at the same thread count.",
        "",
        "| algorithm | members | torch threads | env steps/s (median) | runs | ratio to QRDQN (same threads) |",
        "|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['algorithm']} | {r['members']} | {r['threads']} | {r['steps_per_s_median']} | "
        f"{r['steps_per_s_runs']} | {r['ratio_to_qrdqn_same_threads']:.2f}x |"
        for r in rows
    ]
    lines += ["", "Each at its best thread count:", "", *summary]
    (RESULTS / f"{args.out}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
