"""A real person in the loop: fly the lander with the arrow keys while the copilot arbitrates (``hrlpc play``)."""

from __future__ import annotations

import csv
import datetime as _dt
import pathlib
from typing import Any

import numpy as np

from sb3_hrlpc.envs.lunar_lander_target import VIEWPORT_H, VIEWPORT_W, LunarLanderTarget
from sb3_hrlpc.envs.wrappers import SharedAutonomyEnv

ACTION_NAMES = ("noop", "left engine", "main engine", "right engine")
LOG_FIELDS = ("time", "episode", "seed", "mode", "outcome", "steps", "return", "overridden_steps", "target_x")
STATUS_H = 70


class PlaySession:
    """One pygame window in which a person flies, alone or with a shared-control copilot.

    The window shows the lander with the flags at the target, and a status bar: the person's action, the applied
    action and who is in control on this step (``human`` when the person's action is kept, ``copilot`` when it is
    replaced or overridden), the score so far and, at the end, the outcome. Every finished episode is appended to the
    CSV log ``log_path``.

    :param policy: a :class:`~sb3_hrlpc.SharedControlPolicy`, or ``None`` to fly solo
    :param pilot: who flies; ``None`` opens a :class:`~sb3_hrlpc.pilots.KeyboardPilot` (arrow keys)
    :param log_path: CSV file the episodes are appended to
    :param fps: frames per second of the window (the physics runs at 50 steps per second)
    :param env_kwargs: keyword arguments for :class:`~sb3_hrlpc.envs.LunarLanderTarget`
    """

    def __init__(
        self,
        policy: Any | None = None,
        pilot: Any | None = None,
        log_path: str | pathlib.Path = "hrlpc_play_log.csv",
        fps: int = 50,
        env_kwargs: dict[str, Any] | None = None,
    ) -> None:
        import pygame

        self.pygame = pygame
        pygame.init()
        self.screen = pygame.display.set_mode((VIEWPORT_W, VIEWPORT_H + STATUS_H))
        pygame.display.set_caption("HRLPC shared control" if policy is not None else "HRLPC solo flight")
        self.font = pygame.font.Font(None, 24)
        self.clock = pygame.time.Clock()
        if pilot is None:
            from sb3_hrlpc.pilots import KeyboardPilot

            pilot = KeyboardPilot()
        self.pilot = pilot
        self.policy = policy
        self.fps = fps
        self.env = SharedAutonomyEnv(LunarLanderTarget(render_mode="rgb_array", **(env_kwargs or {})), pilot)
        self.log_path = pathlib.Path(log_path)
        #: per step of the last episode: the human's action, the applied action and who was in control
        self.trace: list[dict[str, Any]] = []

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
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += reward
            steps += 1
            colour = (120, 220, 120) if in_control == "human" else (240, 170, 60)
            lines = [
                (
                    f"target x = {info['target_x']:+.2f}   step {steps}   score {total:7.1f}   ({mode})",
                    (230, 230, 230),
                ),
                (
                    f"you: {ACTION_NAMES[human]:<13} applied: {ACTION_NAMES[action]:<13} in control: {in_control}",
                    colour,
                ),
            ]
            if terminated or truncated:
                outcome = info["outcome"]
                lines.append((f"outcome: {outcome}", (255, 255, 255)))
            self._draw(lines)
            self.clock.tick(self.fps)
            if terminated or truncated or (max_steps is not None and steps >= max_steps):
                break
        if outcome == "quit" and not self.quit_requested:
            outcome = "stopped"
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
        return row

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
) -> list[dict[str, Any]]:
    """Open a window and fly ``n_episodes`` episodes (see :class:`PlaySession`); returns the log rows."""
    session = PlaySession(policy, pilot=pilot, log_path=log_path, fps=fps)
    rows = []
    try:
        for episode in range(n_episodes):
            rows.append(session.play_episode(episode, None if seed is None else seed + episode, max_steps))
            if session.quit_requested:
                break
    finally:
        session.close()
    return rows
