"""Beyond the pilots: HRLPC over a population with no expert, beside QR-DQN and the best pilot, over seeds.

The constraint pilots are :func:`sb3_hrlpc.pilots.flawed_pilot_population`: every pilot's *intended* policy is
flawed (attitude, braking, aim, reaction, descent), so no constraint is the answer. HRLPC's members are
:func:`sb3_hrlpc.constraints.graded_constraint_family` of those pilots (from each pilot's acceptable actions up
to ``Unconstrained``); the table says how many actions each member allows on the states HRLPC visited.
``sb3_contrib.QRDQN`` learns with the same hyperparameters (``benchmarks/settings.py``) for the same env steps;
"best pilot" is the flawed pilot whose intended policy lands most often on the same evaluation episodes.

During training, every ``--eval-every`` env steps, each model's greedy policy (HRLPC: the best active member)
flies the same ``--episodes`` seeded episodes of the plain env (no feedback): the curves. At the end HRLPC's
every member flies them too. Eliminations are recorded with their env step. Statistics over seeds: mean with a
95% percentile bootstrap interval and the interquartile mean.

Writes ``beyond_pilots.md``, ``beyond_pilots.csv`` (one row per algorithm, seed and checkpoint),
``beyond_pilots.members.csv`` (HRLPC's members per seed), ``beyond_pilots.histories.csv`` (each member's
per-episode return and TD error ``delta_tau^k``, to study the elimination rule offline) and
``beyond_pilots.png`` under ``--out``; while a run goes on, ``<name>.seed<N>.partial.json`` holds its checkpoints
so far.

    python -m benchmarks.beyond_pilots --timesteps 150000 --seeds 0 1 2 --workers 2
    python -m benchmarks.beyond_pilots --quick   # smoke run, a few minutes
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing
import pathlib
import platform
import shlex
import sys
import time
from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd
import torch as th
from sb3_contrib import QRDQN
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

import sb3_hrlpc  # noqa: F401  (registers the env)
from benchmarks.learning import bootstrap_ci, evaluate_greedy, interquartile_mean
from benchmarks.settings import N_QUANTILES, NET_ARCH, PEER_KWARGS
from sb3_hrlpc import HRLPC
from sb3_hrlpc.common.reporting import markdown_table
from sb3_hrlpc.constraints import graded_constraint_family
from sb3_hrlpc.envs import HumanFeedback
from sb3_hrlpc.pilots import flawed_pilot_population

ENV_ID = "sb3_hrlpc/LunarLanderTarget-v0"
COLORS = {"HRLPC": "tab:blue", "QRDQN": "tab:orange", "best pilot": "tab:green"}


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One training run.

    :param algorithm: ``"HRLPC"`` or ``"QRDQN"``
    :param seed: the training seed (model and env)
    :param timesteps: env steps of training
    :param eval_every: env steps between greedy evaluations
    :param eval_episodes: greedy evaluation episodes (``N``)
    :param eval_seed: evaluation episode ``j`` uses seed ``eval_seed + j`` for every model
    :param hrlpc_kwargs: HRLPC's own options (levers) for this run
    :param learning_rate: the learning rate of both algorithms
    """

    algorithm: str
    seed: int
    timesteps: int
    eval_every: int
    eval_episodes: int
    eval_seed: int
    hrlpc_kwargs: tuple[tuple[str, Any], ...] = ()
    learning_rate: float = PEER_KWARGS["learning_rate"]
    partial: str | None = None


def member_histories(model: HRLPC, seed: int) -> list[dict[str, Any]]:
    """Each member's per-episode return and TD error ``delta_tau^k``, one row per explored episode."""
    return [
        dict(seed=seed, member=m.name, episode=i, episode_return=r, td_error=td)
        for m in model.members
        for i, (r, td) in enumerate(zip(m.returns, m.td_errors))
    ]


class GreedyCheckpoints(BaseCallback):
    """Every ``every`` env steps, the greedy policy flies the evaluation episodes (on its own envs)."""

    def __init__(self, every: int, n_episodes: int, seed: int, partial: str | None = None) -> None:
        super().__init__()
        self.every, self.n_episodes, self.seed, self.partial = every, n_episodes, seed, partial
        self.rows: list[dict[str, Any]] = []
        self._next = every

    def evaluate(self) -> None:
        episodes = evaluate_greedy(self.model, self.n_episodes, self.seed)
        outcomes = np.array([e["outcome"] for e in episodes])
        row: dict[str, Any] = dict(
            timestep=int(self.model.num_timesteps),
            success=float(np.mean(outcomes == "landed")),
            crash=float(np.mean(outcomes == "crashed")),
            timeout=float(np.mean(outcomes == "timeout")),
            episode_return=float(np.mean([e["episode_return"] for e in episodes])),
        )
        if isinstance(self.model, HRLPC):
            best = self.model.best_member()
            active = self.model.active_mask()
            allowed = self.model.mean_allowed_actions()
            row.update(
                best_member=best.name,
                active_members=int(active.sum()),
                best_allowed=float(allowed[best.index]) if allowed is not None else float("nan"),
                active_allowed=float(np.mean(allowed[active])) if allowed is not None else float("nan"),
            )
        self.rows.append(row)
        if self.partial is not None and isinstance(self.model, HRLPC):
            # so that a run stopped before its end still leaves its curve and the members' histories
            payload = dict(rows=self.rows, histories=member_histories(self.model, self.seed))
            pathlib.Path(self.partial).write_text(json.dumps(payload))

    def _on_step(self) -> bool:
        if self.model.num_timesteps >= self._next:
            self._next += self.every
            self.evaluate()
        return True


def build_model(spec: RunSpec) -> BaseAlgorithm:
    """HRLPC over the graded family of the flawed pilots, or QRDQN, with the shared hyperparameters."""
    env = make_vec_env(lambda: HumanFeedback(gym.make(ENV_ID)), n_envs=1, seed=spec.seed)
    kwargs = {**PEER_KWARGS, "seed": spec.seed, "learning_rate": spec.learning_rate, "buffer_size": 300_000}
    if spec.algorithm == "HRLPC":
        constraints = graded_constraint_family(flawed_pilot_population())
        return HRLPC(
            "MlpPolicy",
            env,
            constraints,
            n_quantiles=N_QUANTILES,
            policy_kwargs=dict(net_arch=NET_ARCH),
            **dict(spec.hrlpc_kwargs),
            **kwargs,
        )
    return QRDQN("MlpPolicy", env, policy_kwargs=dict(net_arch=NET_ARCH, n_quantiles=N_QUANTILES), **kwargs)


def run_one(spec: RunSpec) -> dict[str, Any]:
    """Train one model with greedy checkpoints; for HRLPC also every member's greedy rate and the members."""
    th.set_num_threads(1)
    model = build_model(spec)
    checkpoints = GreedyCheckpoints(spec.eval_every, spec.eval_episodes, spec.eval_seed, spec.partial)
    started = time.perf_counter()
    model.learn(spec.timesteps, callback=checkpoints)
    train_s = time.perf_counter() - started
    if not checkpoints.rows or checkpoints.rows[-1]["timestep"] < model.num_timesteps:
        checkpoints.evaluate()
    rows = [dict(algorithm=spec.algorithm, seed=spec.seed, train_s=round(train_s, 1), **r) for r in checkpoints.rows]
    members, histories = [], []
    if isinstance(model, HRLPC):
        allowed = model.mean_allowed_actions()
        histories = member_histories(model, spec.seed)
        for m in model.members:
            episodes = evaluate_greedy(model, spec.eval_episodes, spec.eval_seed, member=m.index)
            members.append(
                dict(
                    seed=spec.seed,
                    member=m.name,
                    allowed_actions=float(allowed[m.index]) if allowed is not None else float("nan"),
                    active=m.active,
                    episodes=m.n_episodes,
                    mean_return=m.mean_return,
                    greedy_success=float(np.mean([e["outcome"] == "landed" for e in episodes])),
                    greedy_crash=float(np.mean([e["outcome"] == "crashed" for e in episodes])),
                    td_error_median_last40=float(np.nanmedian(m.td_errors[-40:])) if m.td_errors else float("nan"),
                    eliminated_at_timestep=m.eliminated_at_timestep,
                    eliminated_reason=m.eliminated_reason or "",
                )
            )
    print(
        f"[{spec.algorithm} seed {spec.seed}] {model.num_timesteps} steps in {train_s:.0f} s; greedy success "
        + ", ".join(f"{r['timestep']}: {r['success']:.2f}" for r in checkpoints.rows),
        flush=True,
    )
    return dict(rows=rows, members=members, histories=histories)


def pilot_rates(n_episodes: int, seed: int) -> pd.DataFrame:
    """Each flawed pilot's *intended* policy on the evaluation episodes (its knowledge, flown without mistakes)."""
    rows = []
    for pilot in flawed_pilot_population():

        class Intended:
            def predict(self, obs: np.ndarray, deterministic: bool = True, pilot: Any = pilot) -> tuple:
                return np.asarray(pilot.intended_action(obs)).reshape(-1), None

        episodes = evaluate_greedy(Intended(), n_episodes, seed)  # type: ignore[arg-type]
        outcomes = np.array([e["outcome"] for e in episodes])
        success, crash = float(np.mean(outcomes == "landed")), float(np.mean(outcomes == "crashed"))
        rows.append(dict(pilot=pilot.name, success=success, crash=crash))
    return pd.DataFrame(rows)


def summary_table(final: pd.DataFrame, best_pilot: pd.Series, n_resamples: int = 10_000) -> pd.DataFrame:
    """Mean [95% CI] over seeds of the final greedy rates, with the best pilot beside them."""
    rows = []
    for algorithm, group in final.groupby("algorithm", sort=False):
        row: dict[str, Any] = dict(algorithm=algorithm, seeds=len(group))
        for column in ("success", "crash", "timeout", "episode_return"):
            mean, low, high = bootstrap_ci(group[column].to_numpy(), n_resamples)
            fmt = ".1f" if column == "episode_return" else ".2f"
            row[column] = f"{mean:{fmt}} [{low:{fmt}}, {high:{fmt}}]"
        row["success IQM"] = f"{interquartile_mean(group['success'].to_numpy()):.2f}"
        row["train s (median)"] = f"{group['train_s'].median():.0f}"
        rows.append(row)
    rows.append(
        {
            "algorithm": f"best pilot ({best_pilot['pilot']}, intended policy)",
            "seeds": "-",
            "success": f"{best_pilot['success']:.2f}",
            "crash": f"{best_pilot['crash']:.2f}",
        }
    )
    return pd.DataFrame(rows).fillna("-")


def plot(curves: pd.DataFrame, best_rate: float, path: pathlib.Path, n_resamples: int = 2000) -> None:
    """Greedy success against env steps: mean over seeds with a bootstrap band, the best pilot as a line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    rng = np.random.default_rng(0)
    for algorithm, group in curves.groupby("algorithm", sort=False):
        table = group.pivot_table(index="timestep_bin", columns="seed", values="success")
        values = table.to_numpy()
        mean = np.nanmean(values, axis=1)
        draws = rng.integers(0, values.shape[1], size=(n_resamples, values.shape[1]))
        boot = np.nanmean(values[:, draws], axis=2)
        low, high = np.percentile(boot, [2.5, 97.5], axis=1)
        ax.plot(table.index, mean, label=algorithm, color=COLORS.get(algorithm))
        ax.fill_between(table.index, low, high, alpha=0.2, color=COLORS.get(algorithm))
    ax.axhline(best_rate, ls="--", color=COLORS["best pilot"], label="best pilot (intended policy)")
    ax.set_xlabel("env steps")
    ax.set_ylabel("greedy success (landed on target)")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(loc="upper left")
    ax.set_title("No-expert population: mean over seeds, 95% bootstrap band")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=300_000, help="env steps per run (default: 300000)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="training seeds (default: 0 1 2)")
    parser.add_argument("--episodes", type=int, default=30, help="greedy evaluation episodes (default: 30)")
    parser.add_argument("--eval-every", type=int, default=None, help="env steps between evaluations (timesteps/6)")
    parser.add_argument("--algorithms", nargs="+", default=["HRLPC", "QRDQN"], choices=["HRLPC", "QRDQN"])
    parser.add_argument("--learning-rate", type=float, default=PEER_KWARGS["learning_rate"])
    parser.add_argument("--min-explore-share", type=float, default=0.5, help="HRLPC's exploration floor")
    parser.add_argument("--bootstrap", default="supported", choices=["constraint", "supported"])
    parser.add_argument("--conservative-weight", type=float, default=0.0)
    parser.add_argument(
        "--elimination-margin", type=float, default=0.0, help="HRLPC's margin z in standard errors (0: the paper's)"
    )
    parser.add_argument("--workers", type=int, default=2, help="parallel processes, one torch thread each")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path(__file__).parent / "results")
    parser.add_argument("--name", default="beyond_pilots", help="file stem of the results")
    parser.add_argument("--quick", action="store_true", help="smoke run: 6000 steps, 1 seed, 5 episodes")
    args = parser.parse_args(argv)
    if args.quick:
        args.timesteps, args.seeds, args.episodes = 6000, [0], 5
    eval_every = args.eval_every or max(args.timesteps // 6, 1000)
    command = "python -m benchmarks.beyond_pilots " + shlex.join(sys.argv[1:] if argv is None else argv)
    levers = (
        ("min_explore_share", args.min_explore_share),
        ("bootstrap", args.bootstrap),
        ("conservative_weight", args.conservative_weight),
    ) + ((("elimination_margin", args.elimination_margin),) if args.elimination_margin else ())
    specs = [
        RunSpec(
            a,
            s,
            args.timesteps,
            eval_every,
            args.episodes,
            700_000,
            levers,
            args.learning_rate,
            partial=str(args.out / f"{args.name}.seed{s}.partial.json"),
        )
        for s in args.seeds
        for a in args.algorithms
    ]
    args.out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    pilots = pilot_rates(args.episodes, 700_000)
    with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
        results = pool.map(run_one, specs, chunksize=1)
    wall = time.perf_counter() - started

    args.out.mkdir(parents=True, exist_ok=True)
    curves = pd.DataFrame([r for result in results for r in result["rows"]])
    curves["timestep_bin"] = (curves["timestep"] / eval_every).round().astype(int) * eval_every
    curves["command"] = command
    curves.to_csv(args.out / f"{args.name}.csv", index=False)
    members = pd.DataFrame([m for result in results for m in result["members"]])
    if not members.empty:
        members.to_csv(args.out / f"{args.name}.members.csv", index=False)
        histories = pd.DataFrame([h for result in results for h in result["histories"]])
        histories.to_csv(args.out / f"{args.name}.histories.csv", index=False)
    final = curves.sort_values("timestep").groupby(["algorithm", "seed"], sort=False).tail(1)
    best = pilots.sort_values("success", ascending=False).iloc[0]
    plot(curves, float(best["success"]), args.out / f"{args.name}.png")

    lines = [
        "# Beyond the pilots: HRLPC on a population with no expert",
        "",
        f"Command: `{command}`",
        "",
        f"Env `HumanFeedback(gym.make('{ENV_ID}'))` for training; {args.timesteps} env steps per run; seeds "
        f"{args.seeds}. Shared hyperparameters (`benchmarks/settings.py`): {NET_ARCH}, n_quantiles={N_QUANTILES}, "
        f"lr {args.learning_rate:g}, batch 64, gamma 0.99, updates after each episode (one gradient step per env "
        "step), target update every 4 steps, buffer 300k. HRLPC: "
        "`graded_constraint_family(flawed_pilot_population())`, "
        f"T_n = 40, T_l = 0.0125, UCB c = 1, levers {dict(levers)}.",
        f"Evaluation: greedy policy on the plain env, {args.episodes} episodes with seeds 700000 + j, every "
        f"{eval_every} env steps. Success = outcome `landed` (at rest or both legs down inside the pad).",
        f"Machine: {platform.machine()}, torch {th.__version__}, {args.workers} workers with one thread each. "
        f"Wall time: {wall:.0f} s.",
        "",
        "## The pilots' intended policies (their knowledge, no execution mistakes)",
        "",
        markdown_table(pilots, index=False),
        "",
        "## Final greedy rates (mean over seeds [95% bootstrap CI])",
        "",
        markdown_table(summary_table(final, best), index=False),
        "",
    ]
    if not members.empty:
        by_member = (
            members.groupby("member", sort=False)
            .agg(
                allowed_actions=("allowed_actions", "mean"),
                greedy_success=("greedy_success", "mean"),
                greedy_crash=("greedy_crash", "mean"),
                episodes=("episodes", "mean"),
                eliminated=("active", lambda a: int((~a.astype(bool)).sum())),
                td_error_median_last40=("td_error_median_last40", "median"),
            )
            .reset_index()
        )
        lines += [
            "## HRLPC's members (mean over seeds; allowed = mean number of allowed actions on replay states)",
            "",
            markdown_table(by_member, index=False),
            "",
            "## Eliminations",
            "",
        ]
        gone = members[~members["active"].astype(bool)]
        if gone.empty:
            lines.append("No member was eliminated.")
        else:
            lines.append(
                markdown_table(gone[["seed", "member", "eliminated_at_timestep", "eliminated_reason"]], index=False)
            )
        lines.append("")
    lines += [
        "## Curves (greedy success per checkpoint)",
        "",
        markdown_table(
            curves.pivot_table(index=["algorithm", "seed"], columns="timestep_bin", values="success").reset_index(),
            index=False,
        ),
    ]
    (args.out / f"{args.name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
