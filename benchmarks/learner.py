"""Which settings let the members' learner learn the task by itself? ``sb3_contrib.QRDQN`` alone, settings swept.

HRLPC's members are masked QR-DQN learners; a member can only do better than its constraint if the learner under it
learns. This benchmark trains ``sb3_contrib.QRDQN`` (no constraint, no pilots) on
``HumanFeedback(gym.make("sb3_hrlpc/LunarLanderTarget-v0"))`` with several named settings and flies its greedy
policy at checkpoints on the same seeded episodes of the plain env (success = ``outcome == "landed"``: at rest or
both legs down on the pad). Every setting uses 25 quantiles unless its name says otherwise (the quantile Huber
loss costs O(batch x quantiles^2); RL Zoo's 170 cost about 40x per gradient step).

Settings (``SETTINGS``):

- ``paper``: the paper's (lr 1e-4, batch 64, 128x128, target copied every 4 steps, gamma 0.99, updates after each
  episode, epsilon 1 -> 0.05 over 10%): ``benchmarks/settings.py``;
- ``zoo``: RL Zoo's tuned QR-DQN for LunarLander (lr 1.5e-3 decaying linearly, batch 128, 256x256, gamma 0.995,
  target every step, train every 256 steps, 10k warm-up steps, epsilon to 0.07 over 24%), 25 quantiles;
- ``zoo_episode``: ``zoo`` with updates after each episode (HRLPC's schedule: a human in the loop sees no delay
  mid-episode);
- ``zoo_episode_128``: ``zoo_episode`` at 128x128 and batch 64 (the paper's width, cheaper);
- ``dqn_zoo_episode``: RL Zoo's DQN LunarLander settings (lr 6.3e-4, batch 128, 256x256, gamma 0.99, target every
  250 steps, epsilon to 0.1 over 12%), 25 quantiles, updates after each episode.

Runs go to ``--workers`` processes (one torch thread each). Writes ``learner.csv`` (one row per setting, seed and
checkpoint), ``learner.md`` (mean over seeds with a 95% bootstrap interval, steps/s) and ``learner.png`` under
``--out``::

    python -m benchmarks.learner --settings paper zoo zoo_episode --seeds 0 1 --timesteps 100000
    python -m benchmarks.learner --quick   # smoke run, about a minute
"""

from __future__ import annotations

import argparse
import multiprocessing
import pathlib
import shlex
import sys
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd
import torch as th
from sb3_contrib import QRDQN
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.utils import LinearSchedule

import sb3_hrlpc  # noqa: F401  (registers the env)
from sb3_hrlpc.common.reporting import markdown_table
from sb3_hrlpc.envs import HumanFeedback

ENV_ID = "sb3_hrlpc/LunarLanderTarget-v0"
OUTCOMES = ("landed", "landed_off_target", "crashed", "out_of_bounds", "timeout")

_PAPER: dict[str, Any] = dict(
    learning_rate=1e-4,
    buffer_size=100_000,
    learning_starts=1000,
    batch_size=64,
    tau=1.0,
    gamma=0.99,
    train_freq=(1, "episode"),
    gradient_steps=-1,
    target_update_interval=4,
    exploration_fraction=0.1,
    exploration_initial_eps=1.0,
    exploration_final_eps=0.05,
    net_arch=[128, 128],
)
_ZOO: dict[str, Any] = dict(
    learning_rate="lin_1.5e-3",
    buffer_size=100_000,
    learning_starts=10_000,
    batch_size=128,
    tau=1.0,
    gamma=0.995,
    train_freq=256,
    gradient_steps=-1,
    target_update_interval=1,
    exploration_fraction=0.24,
    exploration_initial_eps=1.0,
    exploration_final_eps=0.07,
    net_arch=[256, 256],
)
SETTINGS: dict[str, dict[str, Any]] = {
    "paper": _PAPER,
    "zoo": _ZOO,
    "zoo_episode": {**_ZOO, "train_freq": (1, "episode")},
    "zoo_episode_128": {**_ZOO, "train_freq": (1, "episode"), "net_arch": [128, 128], "batch_size": 64},
    "dqn_zoo_episode": {
        **_ZOO,
        "learning_rate": 6.3e-4,
        "learning_starts": 1000,
        "gamma": 0.99,
        "target_update_interval": 250,
        "exploration_fraction": 0.12,
        "exploration_final_eps": 0.1,
        "train_freq": (1, "episode"),
    },
}


def learning_rate(spec: float | str) -> float | Callable[[float], float]:
    """A constant rate, or ``"lin_X"``: X decaying linearly to 0 over the run (RL Zoo's notation)."""
    if isinstance(spec, str):
        if not spec.startswith("lin_"):
            raise ValueError(f"learning_rate {spec!r}: give a number or 'lin_<number>'.")
        return LinearSchedule(float(spec[4:]), 0.0, 1.0)
    return float(spec)


def build_qrdqn(setting: str, seed: int, n_quantiles: int = 25) -> QRDQN:
    """``sb3_contrib.QRDQN`` with a named setting on the feedback env."""
    kwargs = dict(SETTINGS[setting])
    net_arch = kwargs.pop("net_arch")
    kwargs["learning_rate"] = learning_rate(kwargs["learning_rate"])
    env = HumanFeedback(gym.make(ENV_ID))
    return QRDQN(
        "MlpPolicy",
        env,
        policy_kwargs=dict(net_arch=net_arch, n_quantiles=n_quantiles),
        seed=seed,
        device="cpu",
        **kwargs,
    )


def fly_greedy(model: Any, n_episodes: int, seed: int) -> list[str]:
    """Outcomes of ``n_episodes`` greedy episodes of the plain env, episode ``j`` seeded ``seed + j``, in lock-step."""
    envs = [gym.make(ENV_ID) for _ in range(n_episodes)]
    obs = np.stack([env.reset(seed=seed + j)[0] for j, env in enumerate(envs)])
    outcomes = [""] * n_episodes
    running = np.ones(n_episodes, dtype=bool)
    while running.any():
        rows = np.flatnonzero(running)
        actions, _ = model.predict(obs[rows], deterministic=True)
        for i, action in zip(rows, np.atleast_1d(actions)):
            obs[i], _, terminated, truncated, info = envs[i].step(int(action))
            if terminated or truncated:
                running[i] = False
                outcomes[i] = info["outcome"]
    for env in envs:
        env.close()
    return outcomes


class Checkpoints(BaseCallback):
    """Fly the greedy policy every ``every`` env steps; the time spent flying is not counted as training time."""

    def __init__(self, every: int, n_episodes: int, seed: int) -> None:
        super().__init__()
        self.every, self.n_episodes, self.seed = every, n_episodes, seed
        self.rows: list[dict[str, Any]] = []
        self.eval_s = 0.0
        self.started = 0.0

    def _on_training_start(self) -> None:
        self.started = time.perf_counter()

    def _on_step(self) -> bool:
        if self.num_timesteps % self.every == 0:
            began = time.perf_counter()
            outcomes = np.array(fly_greedy(self.model, self.n_episodes, self.seed))
            self.eval_s += time.perf_counter() - began
            train_s = time.perf_counter() - self.started - self.eval_s
            row = dict(timesteps=self.num_timesteps, train_s=round(train_s, 1))
            row["steps_per_s"] = round(self.num_timesteps / max(train_s, 1e-9), 1)
            row.update({f"{o}_rate": float(np.mean(outcomes == o)) for o in OUTCOMES})
            self.rows.append(row)
        return True


def run_one(job: tuple[str, int, int, int, int, int]) -> list[dict[str, Any]]:
    """Train one setting and seed; one row per checkpoint. Runs in a worker process (one torch thread)."""
    setting, seed, timesteps, every, n_episodes, n_quantiles = job
    th.set_num_threads(1)
    model = build_qrdqn(setting, seed, n_quantiles)
    checkpoints = Checkpoints(every, n_episodes, seed=10_000)
    model.learn(timesteps, callback=checkpoints)
    rows = [dict(setting=setting, seed=seed, n_quantiles=n_quantiles, **row) for row in checkpoints.rows]
    last = rows[-1]
    print(
        f"[{setting} seed {seed}] {last['timesteps']} steps, {last['steps_per_s']:.0f} steps/s; greedy landed "
        + " ".join(f"{r['timesteps'] // 1000}k:{r['landed_rate']:.2f}" for r in rows),
        flush=True,
    )
    return rows


def bootstrap_interval(values: np.ndarray, n_resamples: int = 10_000, seed: int = 0) -> tuple[float, float]:
    """95% percentile bootstrap interval of the mean."""
    rng = np.random.default_rng(seed)
    means = rng.choice(values, size=(n_resamples, len(values)), replace=True).mean(axis=1)
    return float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


def summary(frame: pd.DataFrame) -> pd.DataFrame:
    """Mean landed rate over seeds per setting and checkpoint, with its interval and the training speed."""
    rows = []
    for (setting, timesteps), group in frame.groupby(["setting", "timesteps"], sort=False):
        landed = group["landed_rate"].to_numpy()
        low, high = bootstrap_interval(landed)
        rows.append(
            dict(
                setting=setting,
                timesteps=int(timesteps),
                seeds=len(group),
                landed=round(float(landed.mean()), 3),
                ci95=f"[{low:.2f}, {high:.2f}]",
                per_seed=" ".join(f"{v:.2f}" for v in landed),
                off_target=round(float(group["landed_off_target_rate"].mean()), 3),
                crashed=round(float(group["crashed_rate"].mean()), 3),
                out_of_bounds=round(float(group["out_of_bounds_rate"].mean()), 3),
                timeout=round(float(group["timeout_rate"].mean()), 3),
                steps_per_s=round(float(group["steps_per_s"].median()), 0),
            )
        )
    return pd.DataFrame(rows)


def plot(frame: pd.DataFrame, path: pathlib.Path) -> None:
    """Greedy landed rate against env steps, one line per setting (mean over seeds, seeds as dots)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for setting, group in frame.groupby("setting", sort=False):
        mean = group.groupby("timesteps")["landed_rate"].mean()
        (line,) = ax.plot(mean.index, mean.to_numpy(), marker="o", label=setting)
        ax.scatter(group["timesteps"], group["landed_rate"], color=line.get_color(), alpha=0.35, s=12)
    ax.set_xlabel("env steps")
    ax.set_ylabel("greedy landed on target")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title("QRDQN alone on LunarLanderTarget (25 quantiles)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--timesteps", type=int, default=100_000)
    parser.add_argument("--every", type=int, default=20_000, help="env steps between greedy checkpoints")
    parser.add_argument("--episodes", type=int, default=20, help="greedy episodes per checkpoint")
    parser.add_argument("--n-quantiles", type=int, default=25)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--out", default="benchmarks/results", help="folder for the results")
    parser.add_argument("--name", default="learner", help="file name stem of the results")
    parser.add_argument("--quick", action="store_true", help="smoke run: two settings, 3k steps, 4 episodes")
    args = parser.parse_args(argv)
    if args.quick:
        args.settings, args.seeds, args.timesteps, args.every, args.episodes = (
            ["paper", "zoo_episode"],
            [0],
            3000,
            1500,
            4,
        )
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    command = "python -m benchmarks.learner " + shlex.join(argv if argv is not None else sys.argv[1:])
    jobs = [
        (s, seed, args.timesteps, args.every, args.episodes, args.n_quantiles)
        for s in args.settings
        for seed in args.seeds
    ]
    began = time.perf_counter()
    if args.workers > 1:
        with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
            results = pool.map(run_one, jobs, chunksize=1)
    else:
        results = [run_one(job) for job in jobs]
    frame = pd.DataFrame([row for rows in results for row in rows])
    frame.to_csv(out / f"{args.name}.csv", index=False)
    plot(frame, out / f"{args.name}.png")
    table = summary(frame)
    text = (
        f"# QRDQN alone: which learner settings learn LunarLanderTarget\n\n"
        f"`{command}` ({time.perf_counter() - began:.0f} s wall, {args.workers} worker(s), one torch thread each; "
        f"{args.n_quantiles} quantiles; greedy flights on {args.episodes} seeded episodes per checkpoint; "
        f"landed = at rest or both legs down on the pad; steps/s counts training only)\n\n"
        + markdown_table(table, index=False)
        + f"\n\n![curves]({args.name}.png)\n"
    )
    (out / f"{args.name}.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
