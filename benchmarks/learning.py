"""Learning benchmark: HRLPC beside its unconstrained peer ``sb3_contrib.QRDQN``, over several seeds.

Both algorithms learn on ``HumanFeedback(gym.make("sb3_hrlpc/LunarLanderTarget-v0"))`` with identical
hyperparameters: ``benchmarks/settings.py``'s default learner settings (``learner_settings("tuned")``: 128x128
networks, ``n_quantiles=25`` (the quantile Huber loss costs O(batch x N^2)), batch 64, RL Zoo's decaying rate,
gamma and epsilon schedule; results made before the tuned settings used the paper's: lr 1e-4, gamma 0.99, target
every 4 steps, epsilon 1.0 -> 0.05 over 10%), ``train_freq=(1, "episode")`` with ``gradient_steps=-1`` (one
gradient step per env step, done after each episode), ``learning_starts=1000`` and buffer 100k. HRLPC has the 15
members of ``pilot_constraint_family(pilot_population())`` (unconstrained, 10 single pilots, 4 unions).

During training every episode is recorded (env step at its end, ``is_success``, outcome, return with and without
the feedback reward, and for HRLPC the member that explored it). After training each model's greedy policy
(HRLPC: ``predict(obs, deterministic=True)``, the best active member; QRDQN: deterministic ``predict``) flies the
same ``--episodes`` seeded episodes of the plain env (no feedback); HRLPC's unconstrained member is evaluated too,
as a diagnostic. Statistics over seeds: mean with a 95% percentile bootstrap interval (10000 resamples) and the
interquartile mean.

Runs go to ``--workers`` processes (one torch thread each); writes ``learning.md``, ``learning.csv`` (one row per
algorithm and seed), ``learning.episodes.csv`` (every training episode), ``learning.members.csv`` (HRLPC's members
per seed) and ``learning.png`` under ``--out``.

    python -m benchmarks.learning --timesteps 25000 --seeds 0 1 2 --episodes 30
    python -m benchmarks.learning --quick   # smoke run, about a minute
"""

from __future__ import annotations

import argparse
import dataclasses
import multiprocessing
import os
import pathlib
import platform
import shlex
import sys
import time
import warnings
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
from benchmarks.settings import N_QUANTILES, NET_ARCH, PEER_KWARGS, describe
from sb3_hrlpc import HRLPC
from sb3_hrlpc.common.reporting import markdown_table
from sb3_hrlpc.constraints import pilot_constraint_family
from sb3_hrlpc.envs import HumanFeedback
from sb3_hrlpc.hrlpc import UCBSchedulerCallback
from sb3_hrlpc.pilots import pilot_population

ENV_ID = "sb3_hrlpc/LunarLanderTarget-v0"
ALGORITHMS = ("HRLPC", "QRDQN")
OUTCOMES = ("landed", "landed_off_target", "crashed", "out_of_bounds", "timeout")
COLORS = {"HRLPC": "tab:blue", "QRDQN": "tab:orange", "HRLPC [unconstrained member]": "tab:gray"}


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One training run.

    :param algorithm: ``"HRLPC"`` or ``"QRDQN"``
    :param seed: the training seed (model and env)
    :param timesteps: env steps of training
    :param eval_episodes: greedy evaluation episodes after training (``N``)
    :param eval_seed: evaluation episode ``j`` uses seed ``eval_seed + j`` for every model
    :param learning_starts: env steps of random actions before learning
    """

    algorithm: str
    seed: int
    timesteps: int
    eval_episodes: int
    eval_seed: int
    learning_starts: int = 1000


class EpisodeRecorder(BaseCallback):
    """Records every finished training episode; for HRLPC also the member that explored it.

    HRLPC's scheduler callback runs before this one and names the exploring member in the finished episode's
    ``info["hrlpc_explorer"]``; QRDQN's episodes get an empty explorer.
    """

    def __init__(self) -> None:
        super().__init__()
        self.episodes: list[dict[str, Any]] = []

    def _on_step(self) -> bool:
        for done, info in zip(self.locals["dones"], self.locals["infos"]):
            if not done:
                continue
            episode_return = float(info["episode"]["r"])  # Monitor (outermost): includes the feedback reward
            self.episodes.append(
                dict(
                    timestep=int(self.num_timesteps),
                    success=bool(info.get("is_success", False)),
                    outcome=info.get("outcome", "?"),
                    length=int(info["episode"]["l"]),
                    episode_return=episode_return,
                    task_return=episode_return - float(info.get("feedback", 0.0)),
                    explorer=info.get(UCBSchedulerCallback.INFO_KEY, ""),
                )
            )
        return True


def build_model(algorithm: str, seed: int, learning_starts: int) -> BaseAlgorithm:
    """HRLPC with the 15-member pilot family or QRDQN, with the shared hyperparameters, on the feedback env.

    :param algorithm: ``"HRLPC"`` or ``"QRDQN"``
    :param seed: seed of the model and of the env
    :param learning_starts: env steps of random actions before learning
    """
    env = make_vec_env(lambda: HumanFeedback(gym.make(ENV_ID)), n_envs=1, seed=seed)
    kwargs = {**PEER_KWARGS, "learning_starts": learning_starts, "seed": seed}
    if algorithm == "HRLPC":
        constraints = pilot_constraint_family(pilot_population())
        return HRLPC(
            "MlpPolicy", env, constraints, n_quantiles=N_QUANTILES, policy_kwargs=dict(net_arch=NET_ARCH), **kwargs
        )
    if algorithm == "QRDQN":
        return QRDQN("MlpPolicy", env, policy_kwargs=dict(net_arch=NET_ARCH, n_quantiles=N_QUANTILES), **kwargs)
    raise ValueError(f"Unknown algorithm {algorithm!r}; choose from {ALGORITHMS}.")


def evaluate_greedy(model: BaseAlgorithm, n_episodes: int, seed: int, **predict_kwargs: Any) -> list[dict[str, Any]]:
    """Fly ``n_episodes`` episodes of the plain env (no feedback) with the model's greedy policy.

    Episode ``j`` is reset with seed ``seed + j`` (same target and terrain for every model); all episodes run in
    lock-step so the policy is called once per step on a batch.

    :param model: a trained HRLPC or QRDQN
    :param n_episodes: number of episodes (``N``)
    :param seed: seed of the first episode
    :param predict_kwargs: extra keywords of ``predict`` (``member=`` for HRLPC)
    :return: one dict per episode: seed, outcome, success, crash, steps, return
    """
    envs = [gym.make(ENV_ID) for _ in range(n_episodes)]
    obs = np.stack([env.reset(seed=seed + j)[0] for j, env in enumerate(envs)])
    running = np.ones(n_episodes, dtype=bool)
    returns, steps = np.zeros(n_episodes), np.zeros(n_episodes, dtype=int)
    outcomes = [""] * n_episodes
    while running.any():
        rows = np.flatnonzero(running)
        actions, _ = model.predict(obs[rows], deterministic=True, **predict_kwargs)
        for i, action in zip(rows, np.atleast_1d(actions)):
            obs[i], reward, terminated, truncated, info = envs[i].step(int(action))
            returns[i] += float(reward)
            steps[i] += 1
            if terminated or truncated:
                running[i] = False
                outcomes[i] = info["outcome"]
    for env in envs:
        env.close()
    return [
        dict(seed=seed + j, outcome=outcomes[j], steps=int(steps[j]), episode_return=float(returns[j]))
        for j in range(n_episodes)
    ]


def summarise_eval(episodes: list[dict[str, Any]]) -> dict[str, float]:
    """Rates of each outcome and the mean return of evaluated episodes."""
    outcomes = np.array([e["outcome"] for e in episodes])
    row = {f"eval_{o}_rate": float(np.mean(outcomes == o)) for o in OUTCOMES}
    row["eval_success"] = row.pop("eval_landed_rate")
    row["eval_crash"] = row.pop("eval_crashed_rate")
    row["eval_return"] = float(np.mean([e["episode_return"] for e in episodes]))
    return row


def run_one(spec: RunSpec) -> dict[str, Any]:
    """Train one model, record its episodes, evaluate it greedily; runs in a worker process (one thread)."""
    th.set_num_threads(1)
    model = build_model(spec.algorithm, spec.seed, spec.learning_starts)
    recorder = EpisodeRecorder()
    started = time.perf_counter()
    model.learn(spec.timesteps, callback=recorder, progress_bar=False)
    train_s = time.perf_counter() - started
    started = time.perf_counter()
    evaluations = {spec.algorithm: evaluate_greedy(model, spec.eval_episodes, spec.eval_seed)}
    extra: dict[str, Any] = {}
    if isinstance(model, HRLPC):
        evaluations["HRLPC [unconstrained member]"] = evaluate_greedy(
            model, spec.eval_episodes, spec.eval_seed, member="unconstrained"
        )
        extra["best_member"] = model.best_member().name
        extra["active_members"] = int(model.active_mask().sum())
        extra["diagnostics"] = unconstrained_diagnostics(model, spec.seed)
        extra["members"] = [
            dict(
                seed=spec.seed,
                member=m.name,
                active=m.active,
                episodes=m.n_episodes,
                mean_return=m.mean_return,
                eliminated_at_timestep=m.eliminated_at_timestep,
            )
            for m in model.members
        ]
    eval_s = time.perf_counter() - started
    episodes = recorder.episodes
    last = episodes[-min(50, len(episodes)) :] if episodes else []
    rows = []
    n_own = len(episodes)
    for name, evaluated in evaluations.items():
        if name == "HRLPC [unconstrained member]":  # its own training episodes (those it explored)
            own = [e for e in episodes if e["explorer"] == "unconstrained"]
            last, n_own = own[-min(50, len(own)) :], len(own)
        rows.append(
            dict(
                algorithm=name,
                seed=spec.seed,
                timesteps=int(model.num_timesteps),
                train_s=round(train_s, 1),
                steps_per_s=round(model.num_timesteps / train_s, 1),
                eval_s=round(eval_s, 1),
                train_episodes=n_own,
                train_success_last50=float(np.mean([e["success"] for e in last])) if last else float("nan"),
                **summarise_eval(evaluated),
                best_member=extra.get("best_member", "-") if name == "HRLPC" else "-",
                active_members=extra.get("active_members", 1),
            )
        )
    for e in episodes:
        e.update(algorithm=spec.algorithm, seed=spec.seed)
    print(
        f"[{spec.algorithm} seed {spec.seed}] {model.num_timesteps} steps in {train_s:.0f} s "
        f"({model.num_timesteps / train_s:.0f} steps/s), {len(episodes)} episodes; greedy success "
        + ", ".join(f"{r['algorithm']}: {r['eval_success']:.2f}" for r in rows),
        flush=True,
    )
    return dict(rows=rows, episodes=episodes, members=extra.get("members", []), diagnostics=extra.get("diagnostics"))


def unconstrained_diagnostics(model: HRLPC, seed: int, n_states: int = 2000) -> dict[str, Any]:
    """Why the unconstrained member may fail: the actions in the shared replay buffer, and how often its greedy
    action on replay states is one that no pilot constraint allows there (an action the data never shows in such
    states, valued by extrapolation only).

    :param model: a trained HRLPC with an ``"unconstrained"`` member
    :param seed: seed of the state sample
    :param n_states: replay states to check
    """
    buffer = model.replay_buffer
    size = buffer.size()
    actions = buffer.actions[:size].reshape(-1).astype(int)
    rng = np.random.default_rng(seed)
    states = buffer.observations[rng.choice(size, size=min(n_states, size), replace=False), 0].astype(np.float32)
    greedy, _ = model.predict(states, deterministic=True, member="unconstrained")
    pilots = [m.constraint for m in model.members if m.name != "unconstrained"]
    union = np.logical_or.reduce([c.mask(states) for c in pilots])
    n_actions = int(model.action_space.n)
    return dict(
        seed=seed,
        buffer_action_share=np.bincount(actions, minlength=n_actions) / len(actions),
        greedy_action_share=np.bincount(greedy, minlength=n_actions) / len(greedy),
        greedy_outside_pilot_union=float(np.mean(~union[np.arange(len(states)), greedy])),
        pilot_union_allowed_per_state=float(union.sum(axis=1).mean()),
    )


# ------------------------------------------------------------------------------------------------- statistics
def bootstrap_ci(
    values: np.ndarray, n_resamples: int = 10_000, confidence: float = 0.95, seed: int = 0
) -> tuple[float, float, float]:
    """Mean of ``values`` and its percentile bootstrap interval (resampling the values, i.e. the seeds).

    :param values: one value per seed
    :param n_resamples: bootstrap resamples
    :param confidence: coverage of the interval
    :param seed: seed of the resampling generator (the same numbers every run)
    :return: ``(mean, low, high)``
    """
    values = np.asarray(values, dtype=float)
    rng = np.random.default_rng(seed)
    means = rng.choice(values, size=(n_resamples, len(values)), replace=True).mean(axis=1)
    tail = (1 - confidence) / 2 * 100
    low, high = np.percentile(means, [tail, 100 - tail])
    return float(values.mean()), float(low), float(high)


def interquartile_mean(values: np.ndarray) -> float:
    """The mean of the middle 50% of ``values`` (rliable's IQM: 25% trimmed from each end)."""
    values = np.sort(np.asarray(values, dtype=float))
    cut = int(np.floor(0.25 * len(values)))
    return float(values[cut : len(values) - cut].mean())


def windowed_curve(episodes: pd.DataFrame, column: str, grid: np.ndarray, window: int) -> np.ndarray:
    """At each env step of ``grid``, the mean of ``column`` over the last ``window`` episodes ended by then."""
    ends = episodes["timestep"].to_numpy()
    values = episodes[column].to_numpy(dtype=float)
    cumulative = np.concatenate([[0.0], np.cumsum(values)])
    n_done = np.searchsorted(ends, grid, side="right")
    start = np.maximum(n_done - window, 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        curve = (cumulative[n_done] - cumulative[start]) / (n_done - start)
    return np.where(n_done > 0, curve, np.nan)


def curves(episodes: pd.DataFrame, column: str, grid: np.ndarray, window: int) -> dict[str, np.ndarray]:
    """``(n_seeds, len(grid))`` windowed curves per algorithm."""
    out = {}
    for algorithm, frame in episodes.groupby("algorithm", sort=False):
        out[algorithm] = np.stack(
            [windowed_curve(f.sort_values("timestep"), column, grid, window) for _, f in frame.groupby("seed")]
        )
    return out


def band(curve: np.ndarray, n_resamples: int = 2000) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over seeds and a 95% percentile bootstrap band at each point (points with a nan are left out)."""
    rng = np.random.default_rng(0)
    idx = rng.integers(0, len(curve), size=(n_resamples, len(curve)))
    with warnings.catch_warnings():  # the first points (no finished episode yet) are nan for every seed
        warnings.simplefilter("ignore", RuntimeWarning)
        means = np.nanmean(curve[idx], axis=1)
        return np.nanmean(curve, axis=0), np.nanpercentile(means, 2.5, axis=0), np.nanpercentile(means, 97.5, axis=0)


# ------------------------------------------------------------------------------------------------------ output
def summary_table(rows: pd.DataFrame, n_resamples: int) -> pd.DataFrame:
    """Mean [95% CI] over seeds, IQM and medians of the headline columns, one row per algorithm."""
    table = []
    for algorithm, frame in rows.groupby("algorithm", sort=False):
        entry: dict[str, Any] = {"algorithm": algorithm, "seeds": len(frame)}
        for column, label in (
            ("eval_success", "success"),
            ("eval_crash", "crash"),
            ("eval_return", "return"),
            ("train_success_last50", "train success (last 50)"),
        ):
            mean, low, high = bootstrap_ci(frame[column].to_numpy(), n_resamples)
            fmt = ".1f" if column == "eval_return" else ".2f"
            entry[f"{label} mean [95% CI]"] = f"{mean:{fmt}} [{low:{fmt}}, {high:{fmt}}]"
            if column == "eval_success":
                entry["success IQM"] = f"{interquartile_mean(frame[column].to_numpy()):.2f}"
        entry["timeout"] = f"{frame['eval_timeout_rate'].mean():.2f}"
        entry["off target"] = f"{frame['eval_landed_off_target_rate'].mean():.2f}"
        entry["out of bounds"] = f"{frame['eval_out_of_bounds_rate'].mean():.2f}"
        entry["train s (median)"] = f"{frame['train_s'].median():.0f}"
        entry["steps/s (median)"] = f"{frame['steps_per_s'].median():.0f}"
        table.append(entry)
    return pd.DataFrame(table).set_index("algorithm")


def member_table(episodes: pd.DataFrame, members: pd.DataFrame, rows: pd.DataFrame) -> pd.DataFrame:
    """HRLPC members over seeds: exploration share, training success when exploring, status at the end."""
    hrlpc = episodes[episodes["algorithm"] == "HRLPC"]
    total = max(len(hrlpc), 1)
    explored = hrlpc.groupby("explorer", sort=False).agg(
        episodes=("success", "size"), train_success=("success", "mean")
    )
    best = rows[rows["algorithm"] == "HRLPC"]["best_member"].value_counts()
    out = members.groupby("member", sort=False).agg(
        active_at_end=("active", "sum"),
        mean_return=("mean_return", "mean"),
        episodes_per_seed=("episodes", "mean"),
    )
    out["explored share"] = (explored["episodes"] / total).reindex(out.index).fillna(0.0)
    out["train success when exploring"] = explored["train_success"].reindex(out.index)
    out["best member (seeds)"] = best.reindex(out.index).fillna(0).astype(int)
    out["active_at_end"] = out["active_at_end"].astype(int)
    columns = [
        "explored share",
        "episodes_per_seed",
        "train success when exploring",
        "mean_return",
        "active_at_end",
        "best member (seeds)",
    ]
    return out[columns]


def plot(
    episodes: pd.DataFrame,
    rows: pd.DataFrame,
    timesteps: int,
    learning_starts: int,
    window: int,
    path: pathlib.Path,
    n_resamples: int,
) -> None:
    """Learning curves (success, task return), greedy evaluation bars with CIs, HRLPC's explorers over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid = np.linspace(0, timesteps, 200)
    fig, axes = plt.subplots(2, 2, figsize=(13, 9))
    for ax, column, label in (
        (axes[0, 0], "success", f"training success rate (last {window} episodes)"),
        (axes[0, 1], "task_return", f"training task return, no feedback (last {window} episodes)"),
    ):
        for algorithm, curve in curves(episodes, column, grid, window).items():
            mean, low, high = band(curve)
            ax.plot(grid, mean, color=COLORS[algorithm], label=f"{algorithm} ({len(curve)} seeds)")
            ax.fill_between(grid, low, high, color=COLORS[algorithm], alpha=0.25)
        ax.axvline(learning_starts, color="black", lw=0.8, ls=":", label="learning starts")
        ax.set_xlabel("env steps")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend()
    ax = axes[1, 0]
    names = list(dict.fromkeys(rows["algorithm"]))
    metrics = (("eval_success", "success"), ("eval_crash", "crash"))
    width = 0.8 / len(names)
    for i, name in enumerate(names):
        frame = rows[rows["algorithm"] == name]
        stats = [bootstrap_ci(frame[c].to_numpy(), n_resamples) for c, _ in metrics]
        x = np.arange(len(metrics)) + (i - (len(names) - 1) / 2) * width
        means = np.array([s[0] for s in stats])
        errors = np.array([[s[0] - s[1] for s in stats], [s[2] - s[0] for s in stats]])
        ax.bar(x, means, width, yerr=errors, capsize=4, color=COLORS.get(name, "tab:green"), label=name)
        for xi, c in zip(x, (c for c, _ in metrics)):
            ax.scatter(np.full(len(frame), xi), frame[c], color="black", s=10, zorder=3)
    ax.set_xticks(np.arange(len(metrics)), [f"greedy {label} rate" for _, label in metrics])
    ax.set_ylim(0, 1.05)
    ax.set_title("greedy policy after training, plain env\n(mean over seeds, 95% bootstrap CI, dots = seeds)")
    ax.legend(fontsize=8)
    ax = axes[1, 1]
    hrlpc = episodes[(episodes["algorithm"] == "HRLPC") & (episodes["explorer"] != "")]
    if len(hrlpc):
        bins = np.linspace(0, timesteps, 11)
        top = hrlpc["explorer"].value_counts().index[:6]
        labelled = hrlpc["explorer"].where(hrlpc["explorer"].isin(top), "other members")
        binned = pd.cut(hrlpc["timestep"], bins, include_lowest=True)
        share = pd.crosstab(binned, labelled, normalize="index")
        order = [*top, *(["other members"] if "other members" in share.columns else [])]
        share = share.reindex(columns=order, fill_value=0.0)  # a member whose episodes all end past the last bin
        centres = (bins[:-1] + bins[1:]) / 2
        bottom = np.zeros(len(share))
        for member in share.columns:
            ax.bar(centres[: len(share)], share[member], bins[1] - bins[0], bottom=bottom, label=member)
            bottom += share[member].to_numpy()
        ax.set_ylim(0, 1)
        ax.legend(fontsize=7, loc="upper left")
    ax.set_xlabel("env steps")
    ax.set_ylabel("share of HRLPC training episodes")
    ax.set_title("which HRLPC member explored (all seeds pooled)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--timesteps", type=int, default=25_000, help="env steps of training per run")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="training seeds")
    parser.add_argument("--episodes", type=int, default=30, help="greedy evaluation episodes per model (N)")
    parser.add_argument("--eval-seed", type=int, default=500_000, help="evaluation episode j uses this seed + j")
    parser.add_argument("--algorithms", nargs="+", default=list(ALGORITHMS), choices=ALGORITHMS)
    parser.add_argument("--workers", type=int, default=2, help="parallel processes (one torch thread each)")
    parser.add_argument("--window", type=int, default=20, help="moving window of the learning curves (episodes)")
    parser.add_argument("--resamples", type=int, default=10_000, help="bootstrap resamples")
    parser.add_argument("--learning-starts", type=int, default=1000)
    parser.add_argument("--quick", action="store_true", help="smoke run: 2 seeds x 2500 steps, 5 episodes")
    parser.add_argument("--out", default=str(pathlib.Path(__file__).resolve().parent / "results"))
    args = parser.parse_args(argv)
    if args.quick:
        args.timesteps, args.seeds, args.episodes = 2500, args.seeds[:2], 5
    if args.timesteps <= args.learning_starts:
        parser.error(f"--timesteps ({args.timesteps}) must exceed --learning-starts ({args.learning_starts}).")
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("TORCHINDUCTOR_COMPILE_THREADS", "1")  # torch.compile of HRLPC's loss: one process

    # longest runs first, so the last worker to finish is not left with a long HRLPC run
    specs = [
        RunSpec(a, s, args.timesteps, args.episodes, args.eval_seed, args.learning_starts)
        for a in sorted(args.algorithms, key=lambda a: a != "HRLPC")
        for s in args.seeds
    ]
    started = time.time()
    context = multiprocessing.get_context("spawn")
    with context.Pool(args.workers, maxtasksperchild=1) as pool:
        results = pool.map(run_one, specs, chunksize=1)
    wall_s = time.time() - started

    rows = pd.DataFrame([r for result in results for r in result["rows"]])
    episodes = pd.DataFrame([e for result in results for e in result["episodes"]])
    members = pd.DataFrame([m for result in results for m in result["members"]])
    rows.to_csv(out / "learning.csv", index=False)
    episodes.to_csv(out / "learning.episodes.csv", index=False)
    if len(members):
        members.to_csv(out / "learning.members.csv", index=False)
    plot(episodes, rows, args.timesteps, args.learning_starts, args.window, out / "learning.png", args.resamples)

    summary = summary_table(rows, args.resamples)
    by_algorithm = {a: f for a, f in rows.groupby("algorithm")}
    differences = []
    if {"HRLPC", "QRDQN"} <= by_algorithm.keys():
        rng = np.random.default_rng(1)
        for column in ("eval_success", "eval_crash", "eval_return"):
            h, q = by_algorithm["HRLPC"][column].to_numpy(), by_algorithm["QRDQN"][column].to_numpy()
            diffs = rng.choice(h, (args.resamples, len(h))).mean(1) - rng.choice(q, (args.resamples, len(q))).mean(1)
            low, high = np.percentile(diffs, [2.5, 97.5])
            differences.append(f"{column}: {h.mean() - q.mean():+.3f} [{low:+.3f}, {high:+.3f}]")
    command = "python -m benchmarks.learning " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
    per_seed_columns = [
        "algorithm",
        "seed",
        "eval_success",
        "eval_crash",
        "eval_return",
        "eval_landed_off_target_rate",
        "eval_timeout_rate",
        "eval_out_of_bounds_rate",
        "train_success_last50",
        "train_episodes",
        "train_s",
        "steps_per_s",
        "best_member",
        "active_members",
    ]
    lines = [
        "# Learning: HRLPC beside QR-DQN",
        "",
        f"Command: `{command.strip()}`",
        "",
        f"Env `HumanFeedback(gym.make('{ENV_ID}'))` for training (+100 at a landing on target, -100 otherwise, at "
        f"the episode's end); {args.timesteps} env steps per run; seeds {args.seeds}. Identical hyperparameters: "
        f"{describe()}, learning_starts={args.learning_starts}, buffer 100k. HRLPC: the 15 "
        "members of `pilot_constraint_family(pilot_population())`, UCB c=1, T_n=40, T_l=0.0125 (defaults).",
        f"Evaluation: greedy policy on the plain env (no feedback), {args.episodes} episodes, episode j with seed "
        f"{args.eval_seed} + j for every model. HRLPC = `predict(obs, deterministic=True)` (its best active member); "
        "`HRLPC [unconstrained member]` is the same models' unconstrained member (diagnostic).",
        f"Statistics over seeds: mean with a 95% percentile bootstrap interval ({args.resamples} resamples of the "
        "seeds) and the interquartile mean (equal to the mean below 4 seeds).",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, torch {th.__version__}, one torch thread per run, "
        f"{args.workers} runs in parallel. Wall time of the whole run: {wall_s:.0f} s.",
        "",
        "## Summary (mean over seeds [95% bootstrap CI])",
        "",
        markdown_table(summary),
        "",
    ]
    if differences:
        lines += ["HRLPC minus QRDQN (greedy, bootstrap over seeds): " + "; ".join(differences) + ".", ""]
        ratio = by_algorithm["QRDQN"]["steps_per_s"].median() / by_algorithm["HRLPC"]["steps_per_s"].median()
        lines += [
            f"Speed: QRDQN trains {ratio:.1f}x as many env steps per second as HRLPC with 15 members (medians over "
            "seeds; train time includes the warm-up and, for HRLPC, `torch.compile` of the loss; runs shared the 2 "
            "cores with each other and with other work, so take the ratio as approximate).",
            "",
        ]
    if len(members):
        eliminated = int((~members["active"].astype(bool)).sum())
        lines += [
            f"Eliminations: {eliminated} member eliminations over {members['seed'].nunique()} seeds; the most episodes "
            f"one member explored in one run: {int(members['episodes'].max())} (elimination needs a member's TD error "
            "stable for T_n = 40 of its own episodes).",
            "",
        ]
    lines += ["## Per seed", "", markdown_table(rows[per_seed_columns], floatfmt=".2f", index=False), ""]
    if len(members):
        lines += [
            "## HRLPC members (over seeds)",
            "",
            "`explored share`: fraction of all HRLPC training episodes (seeds pooled) this member explored; "
            "`mean_return`: its mean training return with feedback (mean over seeds); `active_at_end`: seeds in "
            "which it was still active; `best member (seeds)`: seeds in which greedy HRLPC used it.",
            "",
            markdown_table(member_table(episodes, members, rows), floatfmt=".2f"),
            "",
        ]
    diagnostics = [r["diagnostics"] for r in results if r.get("diagnostics")]
    if diagnostics:
        lines += [
            "## HRLPC's unconstrained member (diagnostic)",
            "",
            "Share of each action (0 noop, 1 left engine, 2 main engine, 3 right engine) in the shared replay buffer "
            "and among the unconstrained member's greedy actions on 2000 replay states; `outside pilot union`: "
            "fraction of those states where its greedy action is one that no single-pilot constraint allows there "
            "(`allowed by union`: mean number of actions the union of the 10 pilot constraints allows per state).",
            "",
            "| seed | buffer actions | greedy actions | outside pilot union | allowed by union |",
            "|---|---|---|---|---|",
        ]
        for d in diagnostics:
            share = " / ".join(f"{v:.2f}" for v in d["buffer_action_share"])
            greedy = " / ".join(f"{v:.2f}" for v in d["greedy_action_share"])
            lines.append(
                f"| {d['seed']} | {share} | {greedy} | {d['greedy_outside_pilot_union']:.2f} | "
                f"{d['pilot_union_allowed_per_state']:.2f} |"
            )
        lines.append("")
    lines += [
        "Files: `learning.csv` (per seed), `learning.episodes.csv` (every training episode with its explorer), "
        "`learning.members.csv` (HRLPC members per seed), "
        "`learning.png` (learning curves with 95% bootstrap bands over seeds, greedy bars, HRLPC explorers).",
        "",
    ]
    (out / "learning.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
