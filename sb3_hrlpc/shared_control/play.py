"""A real person in the loop: fly the lander with the arrow keys while the copilot arbitrates (``hrlpc play``).

The copilot is warmed up before the window opens, so the first frame is drawn at once. Without a display it stops
with a :class:`~sb3_hrlpc.pilots.keyboard.NoDisplayError`. With ``record_path`` every flight is appended to a flight
file of :mod:`sb3_hrlpc.demonstrations`.
"""

from __future__ import annotations

import csv
import datetime as _dt
import os
import pathlib
from typing import Any

import numpy as np

from sb3_hrlpc.demonstrations import Flight, FlightRecorder, append_flights, check_flight_file
from sb3_hrlpc.envs.lunar_lander_target import VIEWPORT_H, VIEWPORT_W, LunarLanderTarget
from sb3_hrlpc.envs.wrappers import SharedAutonomyEnv
from sb3_hrlpc.pilots.keyboard import KEY_HELP_LINE

ACTION_NAMES = ("noop", "left engine", "main engine", "right engine")
LOG_FIELDS = ("time", "episode", "seed", "mode", "outcome", "steps", "return", "overridden_steps", "target_x")
STATUS_H = 92


class PlaySession:
    """One pygame window in which a person flies, alone or with a copilot; a status bar shows the person's and the
    applied action, who is in control, the score, the keys and the outcome. Finished episodes go to ``log_path``.

    :param policy: a :class:`~sb3_hrlpc.SharedControlPolicy`, or ``None`` to fly solo
    :param pilot: who flies; ``None`` opens a :class:`~sb3_hrlpc.pilots.KeyboardPilot` (arrow keys)
    :param log_path: CSV file the episodes are appended to
    :param fps: frames per second of the window (the physics runs at 50 steps per second)
    :param env_kwargs: keyword arguments for :class:`~sb3_hrlpc.envs.LunarLanderTarget`
    :param record_path: flight file (JSON lines, :mod:`sb3_hrlpc.demonstrations`) each flight is appended to;
        ``None`` records nothing
    :raises NoDisplayError: when there is no display and ``SDL_VIDEODRIVER`` is not set
    """

    def __init__(
        self,
        policy: Any | None = None,
        pilot: Any | None = None,
        log_path: str | pathlib.Path = "hrlpc_play_log.csv",
        fps: int = 50,
        env_kwargs: dict[str, Any] | None = None,
        record_path: str | pathlib.Path | None = None,
    ) -> None:
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        import pygame

        from sb3_hrlpc.pilots.keyboard import check_display

        check_display()
        self.pygame = pygame
        if pilot is None:
            from sb3_hrlpc.pilots import KeyboardPilot

            pilot = KeyboardPilot()
        self.pilot = pilot
        self.policy = policy
        self.fps = fps
        self.env = SharedAutonomyEnv(LunarLanderTarget(render_mode="rgb_array", **(env_kwargs or {})), pilot)
        if policy is not None:
            self._warm_up(policy)
        # only the modules the window needs: pygame.init() would also start audio (seconds without a sound server)
        pygame.display.init()
        pygame.font.init()
        self.screen = pygame.display.set_mode((VIEWPORT_W, VIEWPORT_H + STATUS_H))
        pygame.display.set_caption("HRLPC shared control" if policy is not None else "HRLPC solo flight")
        self.font = pygame.font.Font(None, 24)
        self.clock = pygame.time.Clock()
        self.screen.fill((20, 20, 30))
        self.screen.blit(self.font.render("starting ...   " + KEY_HELP_LINE, True, (230, 230, 230)), (10, 10))
        pygame.display.flip()
        self.log_path = pathlib.Path(log_path)
        self.record_path = None if record_path is None else pathlib.Path(record_path)
        if self.record_path is not None:
            check_flight_file(self.record_path)  # before the first flight, so that none is lost
        #: the flights of this session, in order (also appended to ``record_path`` when given)
        self.flights: list[Flight] = []
        #: per step of the last episode: the human's action, the applied action and who was in control
        self.trace: list[dict[str, Any]] = []

    def _warm_up(self, policy: Any) -> None:
        """One throw-away ``predict`` (torch's first-call set-up) before the window opens."""
        observation = np.zeros((1, self.env.observation_space.shape[0]), dtype=np.float32)
        observation[0, -self.env.n_actions] = 1.0  # a valid one-hot of the human's action (noop)
        policy.predict(observation, state=None, episode_start=np.ones(1, dtype=bool))

    @property
    def quit_requested(self) -> bool:
        return bool(getattr(self.pilot, "quit_requested", False))

    def _draw(self, lines: list[tuple[str, tuple[int, int, int]]]) -> None:
        pygame = self.pygame
        frame = self.env.render()
        surface = pygame.surfarray.make_surface(np.transpose(frame, (1, 0, 2)))
        self.screen.fill((20, 20, 30))
        self.screen.blit(surface, (0, 0))
        for row, (text, colour) in enumerate(lines):
            self.screen.blit(self.font.render(text, True, colour), (10, VIEWPORT_H + 6 + 20 * row))
        pygame.display.flip()

    def play_episode(self, episode: int = 0, seed: int | None = None, max_steps: int | None = None) -> dict[str, Any]:
        """Fly one episode; returns its log row (also appended to the CSV log)."""
        obs, info = self.env.reset(seed=seed)
        state, episode_start = None, np.ones(1, dtype=bool)
        total, steps, overridden = 0.0, 0, 0
        mode = "solo" if self.policy is None else "shared"
        outcome = "quit"
        self.trace = []
        recorder = FlightRecorder(getattr(self.pilot, "name", "keyboard"), seed=seed, mode=mode)
        self._draw(self._status(info.get("target_x", 0.0), 0, 0.0, mode, None))  # the first frame, before any step
        while not self.quit_requested:
            human = self.env.pilot_action
            if self.policy is None:
                action = human
            else:
                actions, state = self.policy.predict(obs[None], state=state, episode_start=episode_start)
                action = int(actions[0])
                episode_start[:] = False
            in_control = "human" if action == human else "copilot"
            overridden += int(action != human)
            self.trace.append({"human": human, "applied": action, "in_control": in_control})
            recorder.step(self.env.full_observation, human, action)
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += reward
            steps += 1
            if terminated or truncated:
                outcome = info["outcome"]
            step = (human, action, in_control, outcome if terminated or truncated else None)
            self._draw(self._status(info["target_x"], steps, total, mode, step))
            self.clock.tick(self.fps)
            if terminated or truncated or (max_steps is not None and steps >= max_steps):
                break
        if outcome == "quit" and not self.quit_requested:
            outcome = "stopped"
        if self.policy is not None and outcome not in ("quit", "stopped") and hasattr(self.policy, "observe_outcome"):
            self.policy.observe_outcome(outcome)  # a copilot with a trust learns whom it flies with
        row = {
            "time": _dt.datetime.now().isoformat(timespec="seconds"),
            "episode": episode,
            "seed": seed,
            "mode": mode,
            "outcome": outcome,
            "steps": steps,
            "return": round(total, 3),
            "overridden_steps": overridden,
            "target_x": round(float(info["target_x"]), 4),
        }
        self._append_log(row)
        if steps > 0:
            flight = recorder.finish(outcome, total, float(info["target_x"]))
            self.flights.append(flight)
            if self.record_path is not None:
                append_flights(self.record_path, [flight])
        return row

    @staticmethod
    def _status(
        target_x: float, steps: int, total: float, mode: str, step: tuple[int, int, str, str | None] | None
    ) -> list[tuple[str, tuple[int, int, int]]]:
        """The status bar's lines: target and score; the person's and the applied action; the outcome; the keys."""
        lines = [(f"target x = {target_x:+.2f}   step {steps}   score {total:7.1f}   ({mode})", (230, 230, 230))]
        if step is None:
            lines.append(("ready: press an arrow key to fire an engine", (120, 220, 120)))
        else:
            human, action, in_control, outcome = step
            colour = (120, 220, 120) if in_control == "human" else (240, 170, 60)
            text = f"you: {ACTION_NAMES[human]:<13} applied: {ACTION_NAMES[action]:<13} in control: {in_control}"
            lines.append((text, colour))
            if outcome is not None:
                lines.append((f"outcome: {outcome}", (255, 255, 255)))
        while len(lines) < 3:
            lines.append(("", (0, 0, 0)))
        lines.append((KEY_HELP_LINE, (160, 170, 200)))
        return lines

    def _append_log(self, row: dict[str, Any]) -> None:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        new = not self.log_path.exists()
        with open(self.log_path, "a", newline="") as file:
            writer = csv.DictWriter(file, fieldnames=LOG_FIELDS)
            if new:
                writer.writeheader()
            writer.writerow(row)

    def close(self) -> None:
        self.env.close()
        self.pygame.display.quit()


def play(
    policy: Any | None = None,
    n_episodes: int = 3,
    seed: int | None = None,
    log_path: str | pathlib.Path = "hrlpc_play_log.csv",
    pilot: Any | None = None,
    fps: int = 50,
    max_steps: int | None = None,
    record_path: str | pathlib.Path | None = None,
) -> list[dict[str, Any]]:
    """Open a window and fly ``n_episodes`` episodes (see :class:`PlaySession`); returns the log rows.

    ``policy``, ``log_path``, ``pilot``, ``fps`` and ``record_path`` are those of :class:`PlaySession`.

    :param n_episodes: how many episodes (the session ends earlier when the person quits)
    :param seed: episode ``i`` resets the env with ``seed + i`` (``None``: random episodes)
    :param max_steps: cut each episode after this many steps
    :raises ValueError: when ``n_episodes`` is not a positive integer
    """
    if int(n_episodes) != n_episodes or n_episodes < 1:
        raise ValueError(f"n_episodes must be a positive integer, got {n_episodes!r}.")
    session = PlaySession(policy, pilot=pilot, log_path=log_path, fps=fps, record_path=record_path)
    rows = []
    try:
        for episode in range(n_episodes):
            rows.append(session.play_episode(episode, None if seed is None else seed + episode, max_steps))
            if session.quit_requested:
                break
    finally:
        session.close()
    return rows
