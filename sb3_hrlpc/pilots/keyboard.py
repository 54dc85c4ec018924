"""A real person flying the lander with the arrow keys (pygame)."""

from __future__ import annotations

import os
import sys
from typing import Any

import numpy as np

from sb3_hrlpc.pilots.base import FIRE_LEFT, FIRE_MAIN, FIRE_RIGHT, NOOP

#: The keys, one line each, as ``hrlpc play --help`` and the play window show them.
KEY_HELP = (
    ("UP", "main engine"),
    ("LEFT", "left engine: pushes the lander left"),
    ("RIGHT", "right engine: pushes the lander right"),
    ("no key", "noop (engines off)"),
    ("ESC", "quit (or close the window)"),
)
#: The keys on one short line (the play window's status bar).
KEY_HELP_LINE = "keys: UP main engine | LEFT push left | RIGHT push right | ESC quit"


class NoDisplayError(RuntimeError):
    """There is no display to open a pygame window on, and no headless SDL video driver was chosen."""


def check_display() -> None:
    """Refuse to open a window nobody could see (Linux/BSD without ``DISPLAY`` or ``WAYLAND_DISPLAY``).

    :raises NoDisplayError: when no display is available and ``SDL_VIDEODRIVER`` is not set
    """
    if not sys.platform.startswith(("linux", "freebsd", "openbsd", "netbsd")):
        return
    if os.environ.get("SDL_VIDEODRIVER") or os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return
    raise NoDisplayError(
        "No display to open the game window on: neither DISPLAY nor WAYLAND_DISPLAY is set (an SSH session "
        "without X forwarding, a container or a server?). Run it from a desktop session, connect with `ssh -X`, "
        "or set SDL_VIDEODRIVER=dummy to run without a window on purpose (for tests: nothing is shown)."
    )


class KeyboardPilot:
    """A human at the keyboard: UP main engine (2), LEFT left engine (1, pushes left), RIGHT right engine (3),
    no key noop (0); of several keys held, the one pressed last wins. ESC or closing the window sets
    ``quit_requested`` (then noop). pygame is imported when the pilot is created.

    :param name: the pilot's name
    :param open_window: open a small window showing :data:`KEY_HELP` at ``reset`` when none is open (raises
        :class:`NoDisplayError` without a display)
    """

    def __init__(self, name: str = "keyboard", open_window: bool = True) -> None:
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        try:
            import pygame
        except ImportError as e:  # pragma: no cover - gymnasium[box2d] brings pygame
            raise ImportError('KeyboardPilot needs pygame: pip install "gymnasium[box2d]" (or pygame).') from e
        self._pygame: Any = pygame
        self.name = name
        self.open_window = open_window
        self.key_to_action = {pygame.K_UP: FIRE_MAIN, pygame.K_LEFT: FIRE_LEFT, pygame.K_RIGHT: FIRE_RIGHT}
        self.quit_requested = False
        self._held: list[int] = []  # arrow keys held down, oldest first

    def reset(self, seed: int | None = None) -> None:
        """Bring pygame's display up and forget the keys held (``seed`` is unused).

        :raises NoDisplayError: when a window must be opened and there is no display (see :func:`check_display`)
        """
        pygame = self._pygame
        if not pygame.display.get_init():
            check_display()
            pygame.display.init()
        if self.open_window and pygame.display.get_surface() is None:
            check_display()
            pygame.display.set_mode((400, 120))
            pygame.display.set_caption("sb3_hrlpc: arrow keys fly, ESC quits")
            self._draw_key_help()
        self._held = []
        self.quit_requested = False

    def _draw_key_help(self) -> None:
        """Write the keys into the window this pilot opened."""
        pygame = self._pygame
        surface = pygame.display.get_surface()
        surface.fill((20, 20, 30))
        if not pygame.font.get_init():
            pygame.font.init()
        font = pygame.font.Font(None, 22)
        for row, (key, effect) in enumerate(KEY_HELP):
            surface.blit(font.render(f"{key:<7} {effect}", True, (230, 230, 230)), (10, 8 + 21 * row))
        pygame.display.flip()

    def poll(self) -> None:
        """Read pending pygame events: track the arrow keys held and notice quit requests."""
        pygame = self._pygame
        if not pygame.display.get_init():
            raise RuntimeError("KeyboardPilot needs pygame's display: call reset() before act().")
        for event in pygame.event.get():
            if event.type == pygame.QUIT or (event.type == pygame.KEYDOWN and event.key == pygame.K_ESCAPE):
                self.quit_requested = True
            elif event.type in (pygame.KEYDOWN, pygame.KEYUP) and event.key in self.key_to_action:
                if event.key in self._held:
                    self._held.remove(event.key)
                if event.type == pygame.KEYDOWN:
                    self._held.append(event.key)

    def act(self, obs: np.ndarray) -> int:
        """Return the action of the arrow key pressed last among those held (noop if none, or after quit)."""
        self.poll()
        if self.quit_requested or not self._held:
            return NOOP
        return self.key_to_action[self._held[-1]]

    def close(self) -> None:
        """Close pygame's display (the env's own window too, if it shares it)."""
        self._pygame.display.quit()

    def __repr__(self) -> str:
        return f"KeyboardPilot(name={self.name!r})"
