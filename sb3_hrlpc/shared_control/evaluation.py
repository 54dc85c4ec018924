"""Evaluate shared control: each pilot alone, the agent alone (target known) and the pair, on the same seeds."""

from __future__ import annotations

import copy
import pathlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from sb3_hrlpc.common.masking import masked_argmax_np
from sb3_hrlpc.common.seeding import check_seed
from sb3_hrlpc.envs.lunar_lander_target import LunarLanderTarget
from sb3_hrlpc.envs.wrappers import SharedAutonomyEnv
from sb3_hrlpc.pilots.base import named_pilots
from sb3_hrlpc.shared_control.policy import SharedControlPolicy

#: The three ways of flying an episode.
MODES = ("pilot", "agent", "shared")
#: The per-pilot rates that :meth:`EvaluationResults.summary` averages per mode.
SUMMARY_METRICS = ("win_rate", "crash_rate", "timeout_rate", "mean_steps", "fidelity")
#: The outcome rates of a row besides the win rate (column prefix, outcome).
_OUTCOME_RATES = (("crash", "crashed"), ("timeout", "timeout"), ("off_target", "landed_off_target"))
_OUTCOME_RATES += (("out_of_bounds", "out_of_bounds"),)
#: The rates :func:`plot_rates` draws (column, title).
PLOTTED_RATES = (("win_rate", "Win rate"), ("crash_rate", "Crash rate"), ("fidelity", "Fidelity"))


@dataclass
class EpisodeRecord:
    """One evaluated episode."""

    pilot: str
    mode: str
    seed: int
    outcome: str
    steps: int
    episode_return: float
    #: steps on which the arbitration replaced the human's proposal (shared mode only; 0 otherwise)
    overridden_steps: int
    #: steps on which the executed action was the pilot's proposal
    pilot_action_steps: int = 0

    @property
    def fidelity(self) -> float:
        """Share of this episode's steps on which the human's own action was executed."""
        return self.pilot_action_steps / self.steps if self.steps else float("nan")


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a rate (95% by default), well behaved at 0 and 1."""
    if n == 0:
        return float("nan"), float("nan")
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return float(centre - half), float(centre + half)


class EvaluationResults:
    """Rows of an evaluation (one per pilot and mode) and the episodes behind them.

    ``rows``: dicts with ``pilot``, ``mode``, ``win_rate`` (95% Wilson interval ``win_low`` / ``win_high``),
    ``crash_rate``, ``timeout_rate``, ``off_target_rate``, ``out_of_bounds_rate``, ``mean_steps``, ``mean_return``,
    ``override_rate`` (shared mode only, 0 otherwise), ``fidelity`` and ``n_episodes``. ``str(results)`` is a table.

    ``fidelity`` is the share of steps on which the executed action is the pilot's proposal (it proposes in every
    mode): 1.0 for ``"pilot"``, ``1 - override_rate`` for ``"shared"``, the agent's agreement with the pilot for
    ``"agent"``.
    """

    def __init__(self, episodes: Sequence[EpisodeRecord]) -> None:
        self.episodes = list(episodes)
        self.rows = self._summarise(self.episodes)

    @staticmethod
    def _summarise(episodes: Sequence[EpisodeRecord]) -> list[dict[str, Any]]:
        groups: dict[tuple[str, str], list[EpisodeRecord]] = {}
        for episode in episodes:
            groups.setdefault((episode.pilot, episode.mode), []).append(episode)
        rows = []
        for (pilot, mode), group in groups.items():
            outcomes = np.array([e.outcome for e in group])
            n = len(group)
            wins = int((outcomes == "landed").sum())
            low, high = wilson_interval(wins, n)
            steps = np.array([e.steps for e in group])
            row = {"pilot": pilot, "mode": mode, "win_rate": wins / n, "win_low": low, "win_high": high}
            row |= {f"{name}_rate": float((outcomes == outcome).mean()) for name, outcome in _OUTCOME_RATES}
            row["mean_steps"] = float(steps.mean())
            row["mean_return"] = float(np.mean([e.episode_return for e in group]))
            row["override_rate"] = float(sum(e.overridden_steps for e in group) / max(1, steps.sum()))
            fidelity = sum(e.pilot_action_steps for e in group) / steps.sum() if steps.sum() else np.nan
            rows.append({**row, "fidelity": float(fidelity), "n_episodes": n})
        return rows

    def to_frame(self) -> pd.DataFrame:
        """The rows as a DataFrame."""
        return pd.DataFrame(self.rows)

    def episodes_frame(self) -> pd.DataFrame:
        """Every episode as a DataFrame."""
        return pd.DataFrame([asdict(e) for e in self.episodes])

    def to_csv(self, path: str | pathlib.Path) -> pathlib.Path:
        """Write the rows to a CSV file and return its path."""
        path = pathlib.Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        self.to_frame().to_csv(path, index=False)
        return path

    def summary(self) -> pd.DataFrame:
        """Per mode: mean and median over pilots of :data:`SUMMARY_METRICS` (columns: metric, mean/median)."""
        frame = self.to_frame()
        return frame.groupby("mode", sort=False)[list(SUMMARY_METRICS)].agg(["mean", "median"])

    def summary_frame(self) -> pd.DataFrame:
        """:meth:`summary` as a flat frame: one row per mode, columns ``mode`` and ``<metric>_<mean|median>``."""
        summary = self.summary()
        summary.columns = [f"{metric}_{stat}" for metric, stat in summary.columns]
        return summary.reset_index()

    def __str__(self) -> str:
        frame = self.to_frame()
        columns = ["pilot", "mode", "win_rate", "crash_rate", "timeout_rate", "off_target_rate", "out_of_bounds_rate"]
        columns += ["mean_steps", "mean_return", "override_rate", "fidelity", "n_episodes"]
        return frame[columns].to_string(index=False, float_format=lambda x: f"{x:.3f}")

    def plot(self, path: str | pathlib.Path) -> pathlib.Path:
        """Box plots over pilots of the win rate, crash rate and fidelity per mode (as the paper's Figure 4)."""
        return plot_rates(self.to_frame(), path)


def plot_rates(frame: pd.DataFrame, path: str | pathlib.Path, group: str = "mode") -> pathlib.Path:
    """Horizontal box plots over pilots (a dot each) of :data:`PLOTTED_RATES` in ``frame``, one box per ``group``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = list(dict.fromkeys(frame[group]))
    height = 1.6 + 0.45 * len(groups)
    rates = [(metric, title) for metric, title in PLOTTED_RATES if metric in frame.columns]
    fig, axes = plt.subplots(1, len(rates), figsize=(6 * len(rates), height), sharey=True)
    positions = np.arange(len(groups), 0, -1)  # first group on top
    for ax, (metric, title) in zip(np.atleast_1d(axes), rates):
        data = [frame.loc[frame[group] == g, metric].dropna().to_numpy() for g in groups]
        ax.boxplot(data, positions=positions, orientation="horizontal", widths=0.5)
        for y, values in zip(positions, data):
            ax.scatter(values, np.full(len(values), y) + np.linspace(-0.12, 0.12, len(values)), s=12, alpha=0.6)
        ax.set_title(f"{title} over {frame['pilot'].nunique()} pilots")
        ax.set_xlim(-0.05, 1.05)
        ax.grid(axis="x", alpha=0.3)
    np.atleast_1d(axes)[0].set_yticks(positions, groups)
    fig.tight_layout()
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


_Job = tuple[str, Any, int]  # an episode to fly: pilot name, pilot, seed


def check_copyable(named: list[tuple[str, Any]]) -> None:
    """Refuse a pilot that cannot be copied (every episode flies a fresh copy).

    :raises TypeError: naming the pilot, the reason and what to do instead
    """
    for name, pilot in named:
        try:
            copy.deepcopy(pilot)
        except Exception as e:  # a device handle, a lock, a socket, a window
            raise TypeError(
                f"Pilot {name!r} cannot be copied ({type(e).__name__}: {e}), and evaluate_shared_control flies every "
                "episode with a fresh copy of its pilot. Give the pilot a __deepcopy__ that shares its device, or fly "
                "it in your own loop: env = SharedAutonomyEnv(LunarLanderTarget(), pilot), copilot.predict(...) "
                "(hrlpc play does so for the keyboard)."
            ) from None


def _run_episodes(
    policy: Any, jobs: Sequence[_Job], mode: str, n_envs: int, env_kwargs: dict[str, Any], progress: tqdm
) -> list[EpisodeRecord]:
    """Fly ``jobs`` = ``(pilot name, pilot, seed)`` in ``n_envs`` environments stepped together (a finished slot
    takes the next job). A copilot that learns from outcomes gets one slot per pilot, told each outcome."""
    learns = mode == "shared" and getattr(policy, "learns_from_outcomes", False)
    if learns:
        by_pilot: dict[str, list[_Job]] = {}
        for job in jobs:
            by_pilot.setdefault(job[0], []).append(job)
        queues = list(by_pilot.values())
        n_envs = len(queues)
        policy.reset_pilots(n_envs)
    else:
        n_envs = max(1, min(n_envs, len(jobs)))
        queues = [list(jobs)] * n_envs  # one queue, shared by every slot
    envs = [SharedAutonomyEnv(LunarLanderTarget(**env_kwargs), copy.deepcopy(jobs[0][1])) for _ in range(n_envs)]
    slot_job: list[_Job] = [jobs[0]] * n_envs
    observations = np.zeros((n_envs, *envs[0].observation_space.shape), dtype=np.float32)
    active = np.zeros(n_envs, dtype=bool)
    episode_start = np.ones(n_envs, dtype=bool)
    returns, steps, kept = np.zeros(n_envs), np.zeros(n_envs, dtype=int), np.zeros(n_envs, dtype=int)

    def start_next(i: int) -> None:
        name, pilot, seed = slot_job[i] = queues[i].pop(0)
        envs[i].pilot = copy.deepcopy(pilot)  # pilots keep state (laggy, fatigue): every episode gets its own copy
        observations[i] = envs[i].reset(seed=seed)[0]
        active[i], episode_start[i] = True, True
        returns[i], steps[i], kept[i] = 0.0, 0, 0

    for i in range(n_envs):
        start_next(i)
    state = None
    records: list[EpisodeRecord] = []
    while active.any():
        human = np.array([env.pilot_action for env in envs])
        if mode == "pilot":
            actions = human
        elif mode == "agent":
            full = np.stack([env.full_observation for env in envs])
            actions = masked_argmax_np(policy.view.q_values(full), policy.constraint.mask(full))
        else:
            actions, state = policy.predict(observations, state=state, episode_start=episode_start)
        episode_start[:] = False
        for i in np.flatnonzero(active):
            obs, reward, terminated, truncated, info = envs[i].step(int(actions[i]))
            returns[i] += reward
            steps[i] += 1
            kept[i] += int(actions[i] == human[i])  # the executed action was the pilot's own
            observations[i] = obs
            if terminated or truncated:
                name, _, seed = slot_job[i]
                shared_overrides = int(steps[i] - kept[i]) if mode == "shared" else 0
                record = EpisodeRecord(
                    name, mode, seed, info["outcome"], int(steps[i]), float(returns[i]), shared_overrides, int(kept[i])
                )
                records.append(record)
                if learns:
                    policy.observe_outcome(info["outcome"], env=i)
                progress.update(1)
                if queues[i]:
                    start_next(i)
                else:
                    active[i] = False
    for env in envs:
        env.close()
    return records


def evaluate_shared_control(
    policy: Any,
    pilots: Mapping[str, Any] | Iterable[Any],
    n_episodes: int,
    seed: int = 0,
    modes: Sequence[str] = MODES,
    n_envs: int = 32,
    env_kwargs: dict[str, Any] | None = None,
    progress_bar: bool = False,
) -> EvaluationResults:
    """Evaluate a :class:`~sb3_hrlpc.SharedControlPolicy` with each pilot, in three modes, on paired seeds.

    Modes: ``"pilot"`` (the pilot alone), ``"agent"`` (the member's greedy action, target known) and ``"shared"``
    (the pilot proposes, the copilot decides). Episode ``j`` uses seed ``seed + j`` in every pilot and mode. A copilot
    that ``learns_from_outcomes`` starts knowing no pilot and, in shared mode, flies each pilot's episodes in seed
    order in its own environment (``n_envs`` ignored).

    :param policy: the copilot (its member also flies ``"agent"``); ``None`` will do for ``modes=("pilot",)``
    :param pilots: a mapping name -> pilot, or a list of pilots with a ``name``
    :param n_episodes: episodes per pilot and mode
    :param seed: the first episode's seed
    :param modes: which of :data:`MODES` to run
    :param n_envs: environments stepped together
    :param env_kwargs: keyword arguments for :class:`~sb3_hrlpc.envs.LunarLanderTarget`
    :param progress_bar: show a tqdm progress bar over episodes
    :return: the rows (pilot x mode) and the episodes
    :raises ValueError: for ``n_episodes`` < 1, an unknown mode or a seed that is not a whole number >= 0
    :raises TypeError: for a policy that is not a ``SharedControlPolicy``, or a pilot that cannot be copied
    """
    if isinstance(n_episodes, bool) or int(n_episodes) != n_episodes or n_episodes < 1:
        raise ValueError(f"n_episodes must be a whole number >= 1, got {n_episodes!r}.")
    n_episodes = int(n_episodes)
    unknown = [m for m in modes if m not in MODES]
    if unknown:
        raise ValueError(f"Unknown modes {unknown}; choose from {MODES}.")
    if set(modes) & {"agent", "shared"} and not isinstance(policy, SharedControlPolicy):  # "pilot" needs none
        raise TypeError(
            f"evaluate_shared_control flies a copilot, got {type(policy).__name__}: wrap a trained model as "
            "SharedControlPolicy(model, alpha=..., beta=...), or use SharedControlPolicy.pretrained()."
        )
    seed = check_seed(seed, allow_none=False)  # before any episode: gymnasium refuses a negative one
    named = named_pilots(pilots)
    check_copyable(named)
    seeds = [seed + j for j in range(n_episodes)]
    env_kwargs = dict(env_kwargs or {})
    progress = tqdm(total=len(named) * len(modes) * n_episodes, desc="evaluating", disable=not progress_bar)
    episodes: list[EpisodeRecord] = []
    jobs = [(name, pilot, s) for name, pilot in named for s in seeds]
    try:
        for mode in modes:
            episodes += _run_episodes(policy, jobs, mode, n_envs, env_kwargs, progress)
    finally:
        progress.close()
    order = {name: i for i, (name, _) in enumerate(named)}
    episodes.sort(key=lambda e: (order[e.pilot], MODES.index(e.mode), e.seed))
    return EvaluationResults(episodes)
