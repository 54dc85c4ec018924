"""Beyond the pilots: HRLPC over populations with no expert, beside QR-DQN, a Rainbow-style learner and the best
pilot, over seeds.

Does HRLPC beat both its pilots and an unconstrained learner when every pilot is flawed? ``--population`` picks
the pilots the members' constraints come from (several in one run):

- ``flawed``: :func:`sb3_hrlpc.pilots.flawed_pilot_population` (every pilot's *intended* policy is flawed:
  attitude, braking, aim, reaction, descent), members :func:`sb3_hrlpc.constraints.graded_constraint_family`
  of them (from each pilot's own top-1 policy and acceptable actions up to ``Unconstrained``);
- ``outside``: :func:`benchmarks.outside_flawed.outside_flawed_population`, five flawed pilots of another design
  (Gymnasium's LunarLander heuristic, vectorised, one flaw each), members ``graded_constraint_family(...,
  allowed_actions=1.5)`` (the tolerance calibrated so a pilot's set allows 1.5 actions on average, whatever the
  scale of its scores, as the flawed pilots' sets do). They are not registered pilots, so these constraints
  cannot be saved in a copilot file; training and evaluation need no more;
- ``demonstrations``: ``--flights`` recorded flights of each flawed pilot flying alone (seeded), one member set
  per pilot's flights (:func:`sb3_hrlpc.constraints.demonstration_constraints`: a classifier's top-1 and top-2
  actions), plus ``Unconstrained`` and ``safe`` (:class:`~sb3_hrlpc.constraints.SafetyConstraint`): what
  ``hrlpc train --constraints-from F1 ... F5`` builds from one flight file per pilot.

The algorithms (``--algorithms``), with the same learner settings (``benchmarks/settings.py``: tuned by default,
``--paper-settings`` for the paper's) for the same env steps:

- ``HRLPC`` over the population's members;
- ``QRDQN``: ``sb3_contrib.QRDQN`` (unconstrained, the same network and schedule);
- ``Rainbow-style``: HRLPC with the single ``Unconstrained(4)`` member and ``double_q=True, dueling=True,
  n_steps=3``: the Rainbow parts HRLPC offers on its quantile (QR-DQN) head. It has no C51 distribution (quantiles
  instead), no noisy nets and no prioritized replay (epsilon-greedy and a uniform buffer, as HRLPC's members);
- ``best pilot``: the population's pilot that lands most often on the same evaluation episodes, flying its intended
  policy (for ``demonstrations`` that is the pilot flying alone, as it flew the recorded flights: the flawed pilots
  are deterministic).

During training, every ``--eval-every`` env steps, each model's greedy policy (HRLPC: the best active member)
flies the same ``--episodes`` seeded episodes of the plain env (no feedback): the curves. At the end HRLPC's
every member flies them too. Eliminations are recorded with their env step. Statistics over seeds: mean with a
95% percentile bootstrap interval and the interquartile mean.

Writes ``beyond_pilots.md``, ``beyond_pilots.csv`` (one row per population, algorithm, seed and checkpoint, with
the run's train steps/s; QRDQN's and Rainbow-style's rows repeat under each population, one run each),
``beyond_pilots.members.csv`` (HRLPC's members per seed), ``beyond_pilots.histories.csv``
(each member's per-episode return and TD error ``delta_tau^k``, to study the elimination rule offline) and
``beyond_pilots.png`` (one panel per population) under ``--out``; while a run goes on,
``<name>.<population>.<algorithm>.seed<N>.partial.json`` holds its checkpoints so far.

The full benchmark (3 populations x 3 learners x 3 seeds x 300k steps: 9 HRLPC runs, and 3 QRDQN and 3
Rainbow-style runs, which learn without the pilots and so are shared by the populations)::

    python -m benchmarks.beyond_pilots --population flawed outside demonstrations \\
        --algorithms HRLPC QRDQN Rainbow-style --seeds 0 1 2 --timesteps 300000 --workers 16

Its cost, from 10k-step runs of each on this project's shared 2-core machine (one torch thread per run, the
tuned settings, the checkpoints' evaluations left out): HRLPC learns at about 200 (flawed, 14 members), 255
(outside, 14) and 290 (demonstrations, 12) env steps/s, QRDQN at about 850 and Rainbow-style at about 910. 300k
steps then take about 0.3-0.4 h per HRLPC run and 0.1 h per peer run: about 3.7 core-hours of training for the 15
runs. The evaluations come on top (6 checkpoints of 30 episodes, then 30 episodes of each HRLPC member), and
earlier 300k-step runs here took longer than these rates say (``bp300_s0``: 4087 s for HRLPC, ``q300_s0``: 904 s
for QRDQN, checkpoints included), so plan for 4-9 core-hours: with ``--workers 16`` (every run in parallel) the
wall time is the longest run, about 0.5-1.2 h.

A smoke run of every population and learner (3000 steps each, a few minutes)::

    python -m benchmarks.beyond_pilots --quick --population flawed outside demonstrations \\
        --algorithms HRLPC QRDQN Rainbow-style --workers 1 --out /tmp/pop_quick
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
from benchmarks.outside_flawed import outside_flawed_population
from benchmarks.settings import describe, hrlpc_kwargs, qrdqn_kwargs
from sb3_hrlpc import HRLPC
from sb3_hrlpc.common.reporting import markdown_table
from sb3_hrlpc.constraints import (
    PolicyConstraint,
    SafetyConstraint,
    Unconstrained,
    demonstration_constraints,
    graded_constraint_family,
)
from sb3_hrlpc.demonstrations import record_flights
from sb3_hrlpc.envs import HumanFeedback
from sb3_hrlpc.pilots import flawed_pilot_population

ENV_ID = "sb3_hrlpc/LunarLanderTarget-v0"
POPULATIONS = ("flawed", "outside", "demonstrations")
ALGORITHMS = ("HRLPC", "QRDQN", "Rainbow-style")
COLORS = {"HRLPC": "tab:blue", "QRDQN": "tab:orange", "Rainbow-style": "tab:purple", "best pilot": "tab:green"}
#: The Rainbow parts HRLPC offers, for the "Rainbow-style" learner (with one Unconstrained member).
RAINBOW_KWARGS: dict[str, Any] = dict(double_q=True, dueling=True, n_steps=3)
#: Flight ``j`` of the ``i``-th pilot of the demonstrations population is an episode with seed
#: ``DEMO_SEED + 1000 i + j`` (never one of the evaluation episodes, seeds 700000 + j).
DEMO_SEED = 500_000


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One training run.

    :param algorithm: ``"HRLPC"``, ``"QRDQN"`` or ``"Rainbow-style"``
    :param seed: the training seed (model and env)
    :param timesteps: env steps of training
    :param eval_every: env steps between greedy evaluations
    :param eval_episodes: greedy evaluation episodes (``N``)
    :param eval_seed: evaluation episode ``j`` uses seed ``eval_seed + j`` for every model
    :param hrlpc_kwargs: HRLPC's own options (levers) for this run
    :param learning_rate: the learning rate of every algorithm; ``None``: the learner settings' own
    :param partial: where the checkpoints so far are written while the run goes on (``None``: nowhere)
    :param population: where HRLPC's members come from (:data:`POPULATIONS`)
    :param learner: the named learner settings (``"tuned"`` or ``"paper"``)
    :param flights: recorded flights per pilot for the ``demonstrations`` population
    """

    algorithm: str
    seed: int
    timesteps: int
    eval_every: int
    eval_episodes: int
    eval_seed: int
    hrlpc_kwargs: tuple[tuple[str, Any], ...] = ()
    learning_rate: float | None = None
    partial: str | None = None
    population: str = "flawed"
    learner: str = "tuned"
    flights: int = 20


def population_pilots(population: str) -> list:
    """The pilots of a population: the project's flawed pilots (``flawed``, ``demonstrations``) or the outside
    design's (``outside``)."""
    if population == "outside":
        return outside_flawed_population()
    if population in ("flawed", "demonstrations"):
        return flawed_pilot_population()
    raise ValueError(f"Unknown population {population!r}; choose from {list(POPULATIONS)}.")


def population_constraints(population: str, flights: int = 20, seed: int = 0) -> list[PolicyConstraint]:
    """HRLPC's members for a population (see the module's docstring).

    :param population: ``"flawed"``, ``"outside"`` or ``"demonstrations"``
    :param flights: recorded flights per pilot (``demonstrations`` only)
    :param seed: seeds the demonstration classifiers' fits
    """
    pilots = population_pilots(population)
    if population == "flawed":
        return graded_constraint_family(pilots)
    if population == "outside":
        return graded_constraint_family(pilots, allowed_actions=1.5)
    members: list[PolicyConstraint] = [Unconstrained(4), SafetyConstraint()]
    for i, pilot in enumerate(pilots):
        recorded = record_flights(pilot, flights, seed=DEMO_SEED + 1000 * i)
        members += demonstration_constraints(recorded, source=pilot.name, seed=seed)
    return members


def member_histories(model: HRLPC, seed: int) -> list[dict[str, Any]]:
    """Each member's per-episode return and TD error ``delta_tau^k``, one row per explored episode."""
    return [
        dict(seed=seed, member=m.name, episode=i, episode_return=r, td_error=td)
        for m in model.members
        for i, (r, td) in enumerate(zip(m.returns, m.td_errors))
    ]


class GreedyCheckpoints(BaseCallback):
    """Every ``every`` env steps, the greedy policy flies the evaluation episodes (on its own envs).

    ``eval_s`` sums the seconds spent evaluating, so the training rate can leave them out.
    """

    def __init__(self, every: int, n_episodes: int, seed: int, partial: str | None = None) -> None:
        super().__init__()
        self.every, self.n_episodes, self.seed, self.partial = every, n_episodes, seed, partial
        self.rows: list[dict[str, Any]] = []
        self.eval_s = 0.0
        self._next = every

    def evaluate(self) -> None:
        started = time.perf_counter()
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
        self.eval_s += time.perf_counter() - started

    def _on_step(self) -> bool:
        if self.model.num_timesteps >= self._next:
            self._next += self.every
            self.evaluate()
        return True


def build_model(spec: RunSpec) -> BaseAlgorithm:
    """HRLPC over the population's members, the Rainbow-style learner or QRDQN, with the shared settings."""
    env = make_vec_env(lambda: HumanFeedback(gym.make(ENV_ID)), n_envs=1, seed=spec.seed)
    own = {"seed": spec.seed, "buffer_size": 300_000}
    if spec.learning_rate is not None:
        own["learning_rate"] = spec.learning_rate
    if spec.algorithm == "QRDQN":
        return QRDQN("MlpPolicy", env, **{**qrdqn_kwargs(spec.learner), **own})
    kwargs = {**hrlpc_kwargs(spec.learner), **own}
    if spec.algorithm == "Rainbow-style":
        return HRLPC("MlpPolicy", env, [Unconstrained(4)], **RAINBOW_KWARGS, **kwargs)
    if spec.algorithm != "HRLPC":
        raise ValueError(f"Unknown algorithm {spec.algorithm!r}; choose from {list(ALGORITHMS)}.")
    constraints = population_constraints(spec.population, spec.flights, spec.seed)
    return HRLPC("MlpPolicy", env, constraints, **dict(spec.hrlpc_kwargs), **kwargs)


def run_one(spec: RunSpec) -> dict[str, Any]:
    """Train one model with greedy checkpoints; for HRLPC also every member's greedy rate and the members."""
    th.set_num_threads(1)
    model = build_model(spec)
    checkpoints = GreedyCheckpoints(spec.eval_every, spec.eval_episodes, spec.eval_seed, spec.partial)
    started = time.perf_counter()
    model.learn(spec.timesteps, callback=checkpoints)
    train_s = time.perf_counter() - started - checkpoints.eval_s
    if not checkpoints.rows or checkpoints.rows[-1]["timestep"] < spec.timesteps:
        checkpoints.evaluate()  # (a checkpoint at the last episode's overshoot would share the last one's bin)
    rate = model.num_timesteps / max(train_s, 1e-9)
    head = dict(population=spec.population, algorithm=spec.algorithm, seed=spec.seed)
    rows = [dict(**head, train_s=round(train_s, 1), steps_per_s=round(rate, 1), **r) for r in checkpoints.rows]
    members, histories = [], []
    if isinstance(model, HRLPC):
        allowed = model.mean_allowed_actions()
        histories = [
            dict(population=spec.population, algorithm=spec.algorithm, **h) for h in member_histories(model, spec.seed)
        ]
        for m in model.members:
            episodes = evaluate_greedy(model, spec.eval_episodes, spec.eval_seed, member=m.index)
            members.append(
                dict(
                    **head,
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
        f"[{spec.population} {spec.algorithm} seed {spec.seed}] {model.num_timesteps} steps in {train_s:.0f} s "
        f"({rate:.0f} steps/s); greedy success "
        + ", ".join(f"{r['timestep']}: {r['success']:.2f}" for r in checkpoints.rows),
        flush=True,
    )
    return dict(rows=rows, members=members, histories=histories)


class IntendedPolicy:
    """A pilot's intended policy with a model's ``predict``, for :func:`evaluate_greedy`."""

    def __init__(self, pilot: Any) -> None:
        self.pilot = pilot

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, None]:
        return np.asarray(self.pilot.intended_action(obs)).reshape(-1), None


def pilot_rates(population: str, n_episodes: int, seed: int) -> pd.DataFrame:
    """Each pilot's *intended* policy on the evaluation episodes (its knowledge, flown without mistakes)."""
    rows = []
    for pilot in population_pilots(population):
        episodes = evaluate_greedy(IntendedPolicy(pilot), n_episodes, seed)  # type: ignore[arg-type]
        outcomes = np.array([e["outcome"] for e in episodes])
        success, crash = float(np.mean(outcomes == "landed")), float(np.mean(outcomes == "crashed"))
        rows.append(dict(population=population, pilot=pilot.name, success=success, crash=crash))
    return pd.DataFrame(rows)


def summary_table(
    final: pd.DataFrame, best_pilot: pd.Series, n_resamples: int = 10_000, how: str = "intended policy"
) -> pd.DataFrame:
    """Mean [95% CI] over seeds of the final greedy rates, with the best pilot beside them.

    :param final: one row per algorithm and seed, the last checkpoint's rates
    :param best_pilot: the best pilot's ``pilot``, ``success`` and ``crash``
    :param n_resamples: bootstrap resamples of the intervals
    :param how: how the pilot flew, for its row's label
    """
    rows = []
    for algorithm, group in final.groupby("algorithm", sort=False):
        row: dict[str, Any] = dict(algorithm=algorithm, seeds=len(group))
        for column in ("success", "crash", "timeout", "episode_return"):
            mean, low, high = bootstrap_ci(group[column].to_numpy(), n_resamples)
            fmt = ".1f" if column == "episode_return" else ".2f"
            row[column] = f"{mean:{fmt}} [{low:{fmt}}, {high:{fmt}}]"
        row["success IQM"] = f"{interquartile_mean(group['success'].to_numpy()):.2f}"
        row["train s (median)"] = f"{group['train_s'].median():.0f}"
        row["train steps/s (median)"] = f"{group['steps_per_s'].median():.0f}"
        rows.append(row)
    rows.append(
        {
            "algorithm": f"best pilot ({best_pilot['pilot']}, {how})",
            "seeds": "-",
            "success": f"{best_pilot['success']:.2f}",
            "crash": f"{best_pilot['crash']:.2f}",
        }
    )
    return pd.DataFrame(rows).fillna("-")


def plot(curves: pd.DataFrame, best_rates: dict[str, float], path: pathlib.Path, n_resamples: int = 2000) -> None:
    """Greedy success against env steps, one panel per population: mean over seeds with a bootstrap band, the
    best pilot as a line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    populations = list(dict.fromkeys(curves["population"]))
    fig, axes = plt.subplots(1, len(populations), figsize=(6 * len(populations), 4.2), squeeze=False)
    rng = np.random.default_rng(0)
    for ax, population in zip(axes[0], populations):
        for algorithm, group in curves[curves["population"] == population].groupby("algorithm", sort=False):
            table = group.pivot_table(index="timestep_bin", columns="seed", values="success")
            values = table.to_numpy()
            mean = np.nanmean(values, axis=1)
            draws = rng.integers(0, values.shape[1], size=(n_resamples, values.shape[1]))
            boot = np.nanmean(values[:, draws], axis=2)
            low, high = np.percentile(boot, [2.5, 97.5], axis=1)
            ax.plot(table.index, mean, label=algorithm, color=COLORS.get(algorithm))
            ax.fill_between(table.index, low, high, alpha=0.2, color=COLORS.get(algorithm))
        ax.axhline(best_rates[population], ls="--", color=COLORS["best pilot"], label="best pilot (intended policy)")
        ax.set_xlabel("env steps")
        ax.set_ylabel("greedy success (landed on target)")
        ax.set_ylim(-0.02, 1.02)
        ax.legend(loc="upper left")
        ax.set_title(f"population {population!r}: mean over seeds, 95% bootstrap band")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def members_section(members: pd.DataFrame) -> list[str]:
    """The markdown lines of one population's HRLPC members: allowed actions, greedy rates, eliminations."""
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
    lines = [
        "HRLPC's members (mean over seeds; allowed = mean number of allowed actions on replay states):",
        "",
        markdown_table(by_member, index=False),
        "",
        "Eliminations:",
        "",
    ]
    gone = members[~members["active"].astype(bool)]
    if gone.empty:
        lines.append("No member was eliminated.")
    else:
        lines.append(
            markdown_table(gone[["seed", "member", "eliminated_at_timestep", "eliminated_reason"]], index=False)
        )
    return [*lines, ""]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=300_000, help="env steps per run (default: 300000)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="training seeds (default: 0 1 2)")
    parser.add_argument("--episodes", type=int, default=30, help="greedy evaluation episodes (default: 30)")
    parser.add_argument("--eval-every", type=int, default=None, help="env steps between evaluations (timesteps/6)")
    parser.add_argument(
        "--population",
        nargs="+",
        default=["flawed"],
        choices=POPULATIONS,
        help="where HRLPC's members come from, one or several (default: flawed)",
    )
    parser.add_argument("--algorithms", nargs="+", default=["HRLPC", "QRDQN"], choices=ALGORITHMS)
    parser.add_argument("--flights", type=int, default=20, help="recorded flights per pilot (demonstrations)")
    parser.add_argument(
        "--paper-settings", action="store_true", help="the paper's learner settings instead of the tuned ones"
    )
    parser.add_argument("--learning-rate", type=float, default=None, help="override the learner settings' rate")
    parser.add_argument("--min-explore-share", type=float, default=0.5, help="HRLPC's exploration floor")
    parser.add_argument("--bootstrap", default="supported", choices=["constraint", "supported"])
    parser.add_argument("--conservative-weight", type=float, default=0.0)
    parser.add_argument(
        "--elimination-margin", type=float, default=0.0, help="HRLPC's margin z in standard errors (0: the paper's)"
    )
    parser.add_argument("--workers", type=int, default=2, help="parallel processes, one torch thread each")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path(__file__).parent / "results")
    parser.add_argument("--name", default="beyond_pilots", help="file stem of the results")
    parser.add_argument(
        "--quick", action="store_true", help="smoke run: 3000 steps, 1 seed, 3 episodes, 3 flights per pilot"
    )
    args = parser.parse_args(argv)
    if args.quick:
        args.timesteps, args.seeds, args.episodes, args.flights = 3000, [0], 3, 3
    learner = "paper" if args.paper_settings else "tuned"
    eval_every = args.eval_every or max(args.timesteps // 6, 1000)
    command = "python -m benchmarks.beyond_pilots " + shlex.join(sys.argv[1:] if argv is None else argv)
    levers = (
        ("min_explore_share", args.min_explore_share),
        ("bootstrap", args.bootstrap),
        ("conservative_weight", args.conservative_weight),
    ) + ((("elimination_margin", args.elimination_margin),) if args.elimination_margin else ())
    # QRDQN and Rainbow-style do not use the members: one run of each per seed, shown with every population
    shared = [a for a in args.algorithms if a != "HRLPC"]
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
            partial=str(args.out / f"{args.name}.{p}.{a}.seed{s}.partial.json"),
            population=p,
            learner=learner,
            flights=args.flights,
        )
        for s in args.seeds
        for p in (args.population if "HRLPC" in args.algorithms else [])
        for a in ["HRLPC"]
    ] + [
        RunSpec(
            a,
            s,
            args.timesteps,
            eval_every,
            args.episodes,
            700_000,
            (),
            args.learning_rate,
            population="any",
            learner=learner,
        )  # fmt: skip
        for s in args.seeds
        for a in shared
    ]
    args.out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    pilots = pd.concat([pilot_rates(p, args.episodes, 700_000) for p in args.population], ignore_index=True)
    with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
        results = pool.map(run_one, specs, chunksize=1)
    wall = time.perf_counter() - started

    runs = pd.DataFrame([r for result in results for r in result["rows"]])
    # the peers learn without the pilots: their runs stand beside every population's HRLPC
    peers = runs[runs["population"] == "any"]
    curves = pd.concat(
        [runs[runs["population"] == p] for p in args.population]
        + [peers.assign(population=p) for p in args.population],
        ignore_index=True,
    )
    order = {a: i for i, a in enumerate(ALGORITHMS)}
    curves = curves.sort_values(
        ["algorithm", "seed", "timestep"], key=lambda c: c.map(order) if c.name == "algorithm" else c
    )
    curves = curves.sort_values("population", kind="stable", key=lambda c: c.map(args.population.index))
    curves = curves.reset_index(drop=True)
    curves["timestep_bin"] = (curves["timestep"] / eval_every).round().astype(int) * eval_every
    curves["command"] = command
    curves.to_csv(args.out / f"{args.name}.csv", index=False)
    members = pd.DataFrame([m for result in results for m in result["members"]])
    if not members.empty:
        members.to_csv(args.out / f"{args.name}.members.csv", index=False)
        histories = pd.DataFrame([h for result in results for h in result["histories"]])
        histories.to_csv(args.out / f"{args.name}.histories.csv", index=False)
    final = curves.groupby(["population", "algorithm", "seed"], sort=False).tail(1)  # sorted by timestep above
    best = {
        p: group.sort_values("success", ascending=False).iloc[0]
        for p, group in pilots.groupby("population", sort=False)
    }
    plot(curves, {p: float(b["success"]) for p, b in best.items()}, args.out / f"{args.name}.png")

    lines = [
        "# Beyond the pilots: HRLPC on populations with no expert",
        "",
        f"Command: `{command}`",
        "",
        f"Env `HumanFeedback(gym.make('{ENV_ID}'))` for training; {args.timesteps} env steps per run; seeds "
        f"{args.seeds}; populations {args.population}. Shared settings (`benchmarks/settings.py`): "
        f"{describe(learner)}"
        + (f", learning rate overridden to {args.learning_rate:g}" if args.learning_rate is not None else "")
        + f", buffer 300k. HRLPC: T_n = 40, T_l = 0.0125, UCB c = 1, levers {dict(levers)}; Rainbow-style: HRLPC "
        f"with one Unconstrained member and {RAINBOW_KWARGS} (no C51, noisy nets or prioritized replay). QRDQN and "
        "Rainbow-style learn without the pilots: the same runs are shown beside every population. Demonstrations: "
        f"{args.flights} flights per pilot.",
        f"Evaluation: greedy policy on the plain env, {args.episodes} episodes with seeds 700000 + j, every "
        f"{eval_every} env steps. Success = outcome `landed` (at rest or both legs down inside the pad). Train "
        "steps/s leave the checkpoints' evaluations out.",
        f"Machine: {platform.machine()}, torch {th.__version__}, {args.workers} workers with one thread each. "
        f"Wall time: {wall:.0f} s.",
        "",
    ]
    for population in args.population:
        how = "flying alone" if population == "demonstrations" else "intended policy"
        lines += [
            f"## Population `{population}`",
            "",
            "The pilots flying alone, as in their recorded flights (deterministic: their intended policies):"
            if population == "demonstrations"
            else "The pilots' intended policies (their knowledge, no execution mistakes):",
            "",
            markdown_table(pilots[pilots["population"] == population].drop(columns="population"), index=False),
            "",
            "Final greedy rates (mean over seeds [95% bootstrap CI]):",
            "",
            markdown_table(
                summary_table(final[final["population"] == population], best[population], how=how), index=False
            ),
            "",
        ]
        if not members.empty and (members["population"] == population).any():
            lines += members_section(members[members["population"] == population])
        hrlpc = curves[(curves["population"] == population) & (curves["algorithm"] == "HRLPC")]
        if not hrlpc.empty:
            columns = ["seed", "timestep", "success", "active_members", "best_member", "best_allowed", "active_allowed"]
            lines += [
                "HRLPC over time (active members, the best member, the mean number of actions the best and the "
                "active members allow on replay states):",
                "",
                markdown_table(hrlpc[columns], index=False),
                "",
            ]
        table = curves[curves["population"] == population].pivot_table(
            index=["algorithm", "seed"], columns="timestep_bin", values="success"
        )
        lines += ["Curves (greedy success per checkpoint):", "", markdown_table(table.reset_index(), index=False), ""]
    (args.out / f"{args.name}.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
