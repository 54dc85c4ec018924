"""Recorded flights: what a pilot (a person or a simulated one) did in each episode of LunarLanderTarget.

File format ``sb3_hrlpc.flights/1``: UTF-8 JSON Lines, one flight per line (recording only appends), no pickle.
Keys: ``format`` (``"sb3_hrlpc.flights/1"``); ``pilot`` (name, ``"keyboard"`` for a person); ``timestamp`` (end,
ISO 8601 with UTC offset); ``seed`` (the env's reset seed or ``null``); ``mode`` (``"solo"`` or ``"shared"``: a
copilot arbitrated); ``target_x`` (observation units); ``outcome`` (the env's, or ``quit``: the person quit, or
``stopped``: cut at a step limit); ``return`` (sum of rewards); ``steps`` (T); ``observations`` (T lists of 9
floats, seen before each action); ``actions`` (T pilot actions in 0..3); ``applied`` (T executed actions).
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import pathlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sb3_hrlpc.common.seeding import check_seed
from sb3_hrlpc.pilots.base import N_ACTIONS, OBS_DIM, spawn_seeds

FLIGHT_FORMAT = "sb3_hrlpc.flights/1"
_KEYS = tuple("format pilot timestamp seed mode target_x outcome return steps observations actions applied".split())


@dataclass(frozen=True)
class Flight:
    """One recorded episode.

    :param observations: ``(T, 9)`` float32, the observation the pilot saw before each action
    :param actions: ``(T,)`` int64, the pilot's actions
    :param applied: ``(T,)`` int64, the actions executed (the copilot's where it took over)
    :param target_x: the landing target's x
    :param outcome: how the episode ended (see the module docstring)
    :param episode_return: the sum of the env's rewards
    :param pilot: the pilot's name
    :param seed: the env's reset seed, or ``None``
    :param mode: ``"solo"`` or ``"shared"``
    :param timestamp: when the flight ended (ISO 8601)
    """

    observations: np.ndarray
    actions: np.ndarray
    applied: np.ndarray
    target_x: float
    outcome: str
    episode_return: float
    pilot: str
    seed: int | None = None
    mode: str = "solo"
    timestamp: str = ""

    def __post_init__(self) -> None:
        obs = np.asarray(self.observations, dtype=np.float32).reshape(-1, OBS_DIM)
        actions = np.asarray(self.actions, dtype=np.int64).reshape(-1)
        applied = np.asarray(self.applied, dtype=np.int64).reshape(-1)
        if not (len(obs) == len(actions) == len(applied)):
            raise ValueError(
                f"A flight needs one observation, one pilot action and one applied action per step, got "
                f"{len(obs)} observations, {len(actions)} actions and {len(applied)} applied actions."
            )
        for label, values in (("actions", actions), ("applied", applied)):
            if len(values) and (values.min() < 0 or values.max() >= N_ACTIONS):
                raise ValueError(f"Flight {label} must lie in [0, {N_ACTIONS}), got values {np.unique(values)}.")
        if not np.isfinite(float(self.target_x)):
            raise ValueError(f"Flight target_x must be a finite number, got {self.target_x}.")
        finite = np.isfinite(obs).all(axis=1)
        if not finite.all():
            step = int(np.argmin(finite))
            raise ValueError(f"Flight observations must be finite numbers, got {obs[step].tolist()} at step {step}.")
        if self.mode not in ("solo", "shared"):
            raise ValueError(f"Flight mode must be 'solo' or 'shared', got {self.mode!r}.")
        for key, value in (("observations", obs), ("actions", actions), ("applied", applied)):
            object.__setattr__(self, key, value)

    @property
    def steps(self) -> int:
        """T, the number of steps."""
        return len(self.actions)

    def to_json(self) -> dict[str, Any]:
        """The flight as one JSON object of the file format (plain Python numbers and lists)."""
        seed = None if self.seed is None else int(self.seed)
        values = (FLIGHT_FORMAT, self.pilot, self.timestamp, seed, self.mode, float(self.target_x), self.outcome)
        arrays = (self.observations.tolist(), self.actions.tolist(), self.applied.tolist())
        return dict(zip(_KEYS, (*values, float(self.episode_return), self.steps, *arrays), strict=True))

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Flight:
        """Rebuild a flight from one JSON object of the file format.

        :raises ValueError: when keys are missing, the format is unknown or the arrays disagree
        """
        if not isinstance(data, dict):
            raise ValueError(f"A flight is a JSON object, got {type(data).__name__}.")
        if data.get("format") != FLIGHT_FORMAT:
            raise ValueError(f"Not a flight of format {FLIGHT_FORMAT!r} (its format is {data.get('format')!r}).")
        missing = [key for key in _KEYS if key not in data]
        if missing:
            raise ValueError(f"The flight lacks the keys {missing}.")
        if int(data["steps"]) != len(data["actions"]):
            raise ValueError(f"The flight says it has {data['steps']} steps but holds {len(data['actions'])} actions.")
        observations = np.asarray(data["observations"], dtype=np.float32).reshape(-1, OBS_DIM)
        actions, applied = (np.asarray(data[key], dtype=np.int64) for key in ("actions", "applied"))
        target_x, episode_return = float(data["target_x"]), float(data["return"])
        seed = None if data["seed"] is None else int(data["seed"])
        text = {key: str(data[key]) for key in ("outcome", "pilot", "mode", "timestamp")}
        return cls(observations, actions, applied, target_x, episode_return=episode_return, seed=seed, **text)


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).astimezone().isoformat(timespec="seconds")


class FlightRecorder:
    """Records one flight: :meth:`step` for every action, :meth:`finish` at the end.

    :param pilot: the pilot's name
    :param seed: the env's reset seed
    :param mode: ``"solo"`` or ``"shared"``
    """

    def __init__(self, pilot: str, seed: int | None = None, mode: str = "solo") -> None:
        self.pilot, self.seed, self.mode = str(pilot), seed, mode
        self._observations: list[np.ndarray] = []
        self._actions: list[int] = []
        self._applied: list[int] = []

    @property
    def steps(self) -> int:
        """How many steps are recorded so far."""
        return len(self._actions)

    def step(self, observation: np.ndarray, action: int, applied: int | None = None) -> None:
        """Record the 9-float observation the pilot saw, its action and the one executed (default: the pilot's)."""
        self._observations.append(np.asarray(observation, dtype=np.float32).reshape(OBS_DIM))
        self._actions.append(int(action))
        self._applied.append(int(action if applied is None else applied))

    def finish(self, outcome: str, episode_return: float, target_x: float) -> Flight:
        """The recorded flight, with how it ended, the sum of its rewards and the target's x."""
        arrays = (self._observations, self._actions, self._applied)  # Flight makes arrays of them
        return Flight(
            *arrays, float(target_x), outcome, float(episode_return), self.pilot, self.seed, self.mode, _now()
        )


def check_flight_file(path: str | os.PathLike) -> None:
    """Raise a ValueError when ``path`` is a non-empty file whose first line is not a flight (not to spoil it)."""
    path = pathlib.Path(path)
    if not path.is_file() or path.stat().st_size == 0:
        return
    with open(path, encoding="utf-8", errors="replace") as file:
        first = next((line for line in file if line.strip()), None)  # read_flights skips blank lines too
    if first is None:
        return
    try:
        is_flight = json.loads(first).get("format") == FLIGHT_FORMAT
    except (json.JSONDecodeError, AttributeError):
        is_flight = False
    if not is_flight:
        raise ValueError(
            f"{str(path)!r} is not a flight file (its first line is not a flight of format {FLIGHT_FORMAT!r}); "
            "give a new file, or one that hrlpc play --record wrote."
        )


def append_flights(path: str | os.PathLike, flights: Iterable[Flight]) -> pathlib.Path:
    """Append flights to a flight file (created with its folder if missing), one JSON line each.

    :param path: the file (conventionally ``*.jsonl``)
    :param flights: the flights to add
    :raises ValueError: when ``path`` holds something other than flights
    :raises IsADirectoryError: when ``path`` is a folder
    """
    path = pathlib.Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a directory; give the path of a flight file (for example flights.jsonl).")
    check_flight_file(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a", encoding="utf-8") as file:
        for flight in flights:
            file.write(json.dumps(flight.to_json(), separators=(",", ":")) + "\n")
    return path


def read_flights(paths: str | os.PathLike | Sequence[str | os.PathLike]) -> list[Flight]:
    """Read every flight of one or several flight files, in order.

    :param paths: one file or a sequence of files
    :raises FileNotFoundError: when a file does not exist
    :raises ValueError: when a line is not a valid flight (naming the file, the line and the episode)
    """
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    flights: list[Flight] = []
    for path in map(pathlib.Path, paths):
        if not path.is_file():
            raise FileNotFoundError(f"No flight file {path} (record one with `hrlpc play --record {path}`).")
        with open(path, encoding="utf-8") as file:
            episode = 0
            for number, line in enumerate(file, start=1):
                if not line.strip():
                    continue
                episode += 1
                try:
                    flights.append(Flight.from_json(json.loads(line)))
                except (ValueError, TypeError, KeyError) as e:
                    raise ValueError(
                        f"{path}, line {number}: not a recorded flight (episode {episode} of the file: {e})."
                    ) from e
    return flights


def flight_arrays(flights: Sequence[Flight]) -> tuple[np.ndarray, np.ndarray]:
    """All steps of ``flights`` stacked: observations ``(N, 9)`` float32 and the pilots' actions ``(N,)``."""
    if not flights:
        return np.zeros((0, OBS_DIM), dtype=np.float32), np.zeros(0, dtype=np.int64)
    return (
        np.concatenate([f.observations for f in flights]).astype(np.float32, copy=False),
        np.concatenate([f.actions for f in flights]),
    )


def record_flights(
    pilot: Any,
    n_flights: int,
    path: str | os.PathLike | None = None,
    seed: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
    max_steps: int | None = None,
) -> list[Flight]:
    """Let ``pilot`` (``reset(seed)``, ``act(obs)``) fly ``n_flights`` solo episodes and record them.

    Flight ``i`` resets the env with ``seed + i`` and the pilot with a stream spawned from it.

    :param pilot: who flies
    :param n_flights: how many episodes (>= 0)
    :param path: when given, the flights are appended to this flight file
    :param seed: the first env seed (``None``: random episodes)
    :param env_kwargs: keyword arguments of :class:`~sb3_hrlpc.envs.LunarLanderTarget`
    :param max_steps: cut a flight after this many steps (its outcome is then ``"stopped"``)
    """
    from sb3_hrlpc.envs.lunar_lander_target import LunarLanderTarget

    if int(n_flights) != n_flights or n_flights < 0:
        raise ValueError(f"n_flights must be a non-negative integer, got {n_flights!r}.")
    seed = check_seed(seed)
    name = str(getattr(pilot, "name", type(pilot).__name__))
    env = LunarLanderTarget(**(env_kwargs or {}))
    flights = []
    try:
        for i in range(int(n_flights)):
            env_seed = None if seed is None else seed + i
            obs, info = env.reset(seed=env_seed)
            pilot.reset(seed=None if env_seed is None else spawn_seeds(env_seed, 1)[0])
            recorder = FlightRecorder(name, seed=env_seed)
            total, outcome = 0.0, "stopped"
            while True:
                action = int(pilot.act(obs))
                if getattr(pilot, "quit_requested", False):
                    outcome = "quit"
                    break
                recorder.step(obs, action)
                obs, reward, terminated, truncated, info = env.step(action)
                total += float(reward)
                if terminated or truncated:
                    outcome = info.get("outcome", "timeout" if truncated else "unknown")
                    break
                if max_steps is not None and recorder.steps >= max_steps:
                    break
            flights.append(recorder.finish(outcome, total, float(info.get("target_x", obs[-1]))))
            if outcome == "quit":
                break
    finally:
        env.close()
    if path is not None and flights:
        append_flights(path, flights)
    return flights


__all__ = [
    "FLIGHT_FORMAT",
    "Flight",
    "FlightRecorder",
    "append_flights",
    "check_flight_file",
    "flight_arrays",
    "read_flights",
    "record_flights",
]
