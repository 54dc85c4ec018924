"""Env steps per second of HRLPC with K = 1, 4 and 11 members beside sb3_contrib.QRDQN, in one run, one thread.

Identical hyperparameters for every algorithm: 128x128 networks, ``n_quantiles=25``, batch 64, learning rate 1e-4,
``train_freq=(1, "episode")`` with ``gradient_steps=-1`` (HRLPC's default: one gradient step per env step, done
after each episode), ``target_update_interval=4``, the same ``learning_starts`` and exploration schedule. HRLPC's
members are ``Unconstrained`` plus nested rule constraints (cheap masks), so the numbers measure the algorithm,
not the cost of a constraint. Warm-up (``learning_starts`` random steps) and one short update (which triggers
``torch.compile`` of the loss in HRLPC) are excluded from the timed part; the timed part is ``--steps`` env steps of
learning. The configurations run in interleaved rounds and the median over rounds is reported.

Usage::

    python benchmarks/speed.py --steps 3000 --rounds 3

writes ``benchmarks/results/speed.csv`` and ``benchmarks/results/speed.md``.
"""

from __future__ import annotations

import argparse
import csv
import platform
import shlex
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
from sb3_contrib import QRDQN
from settings import PEER_KWARGS  # benchmarks/settings.py

import sb3_hrlpc  # noqa: F401  (registers the envs)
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


def common_kwargs(args: argparse.Namespace) -> dict:
    return {**PEER_KWARGS, "learning_starts": args.learning_starts, "seed": 0}


def build(name: str, args: argparse.Namespace):
    env, _ = make_env()
    kwargs = common_kwargs(args)
    if name == "QRDQN":
        return QRDQN("MlpPolicy", env, policy_kwargs=dict(net_arch=[128, 128], n_quantiles=25), **kwargs)
    k = int(name.split("K=")[1])
    return HRLPC("MlpPolicy", env, constraints(k), n_quantiles=25, policy_kwargs=dict(net_arch=[128, 128]), **kwargs)


def time_one(name: str, args: argparse.Namespace) -> float:
    """Env steps per second of ``name`` during ``args.steps`` steps of learning."""
    model = build(name, args)
    model.learn(args.learning_starts)  # warm-up: random (allowed) actions, no update
    model.train(gradient_steps=5, batch_size=64)  # first update (compiles HRLPC's loss), not timed
    start_steps = model.num_timesteps
    t0 = time.perf_counter()
    model.learn(args.learning_starts + args.steps, reset_num_timesteps=False)
    elapsed = time.perf_counter() - t0
    return (model.num_timesteps - start_steps) / elapsed


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=3000, help="timed env steps of learning per configuration")
    parser.add_argument("--learning-starts", type=int, default=1000, help="untimed warm-up steps")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved repetitions (median reported)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads for every run (results: speed.md if 1)")
    parser.add_argument("--members", type=int, nargs="+", default=[1, 4, 11], help="HRLPC member counts K")
    args = parser.parse_args(argv)
    th.set_num_threads(args.threads)
    stem = "speed" if args.threads == 1 else f"speed_threads{args.threads}"
    names = ["QRDQN"] + [f"HRLPC K={k}" for k in args.members]
    _, env_id = make_env()
    results: dict[str, list[float]] = {n: [] for n in names}
    for r in range(args.rounds):
        for n in names:
            sps = time_one(n, args)
            results[n].append(sps)
            print(f"round {r + 1}/{args.rounds}  {n:12s} {sps:8.1f} env steps/s", flush=True)
    base = float(np.median(results["QRDQN"]))
    rows = []
    for n in names:
        med = float(np.median(results[n]))
        rows.append(
            dict(
                algorithm=n,
                members=1 if n == "QRDQN" else int(n.split("K=")[1]),
                steps_per_s_median=round(med, 1),
                steps_per_s_runs=" ".join(f"{v:.1f}" for v in results[n]),
                ratio_to_qrdqn=round(med / base, 3),
            )
        )
    command = "python benchmarks/speed.py " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
    RESULTS.mkdir(parents=True, exist_ok=True)
    with open(RESULTS / f"{stem}.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    lines = [
        "# HRLPC speed beside QR-DQN",
        "",
        f"Command: `{command.strip()}`",
        "",
        f"Env `{env_id}`; {args.threads} torch thread(s); {platform.processor() or platform.machine()}, "
        f"torch {th.__version__}. "
        f"Identical hyperparameters: 128x128, n_quantiles=25, batch 64, lr 1e-4, train_freq=(1, 'episode'), "
        f"gradient_steps=-1 (one gradient step per env step), target_update_interval=4, "
        f"learning_starts={args.learning_starts} (untimed). Timed: {args.steps} env steps of learning per run, "
        f"median of {args.rounds} interleaved rounds. HRLPC members: Unconstrained + nested rule constraints.",
        "",
        "| algorithm | members | env steps/s (median) | runs | ratio to QRDQN |",
        "|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['algorithm']} | {r['members']} | {r['steps_per_s_median']} | {r['steps_per_s_runs']} | "
        f"{r['ratio_to_qrdqn']:.2f}x |"
        for r in rows
    ]
    (RESULTS / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
