"""Simulated and real pilots: the target-aware expert, mistake models, the populations and the keyboard.

Importing this package does not import pygame: :class:`KeyboardPilot` imports it when one is created.
"""

from __future__ import annotations

from sb3_hrlpc.pilots.base import DeterministicPilot, Pilot, run_episode
from sb3_hrlpc.pilots.heuristic import HeuristicPilot, gain_variants
from sb3_hrlpc.pilots.keyboard import KeyboardPilot
from sb3_hrlpc.pilots.mistakes import BiasedPilot, FatiguePilot, LaggyPilot, NoisyPilot, SensorPilot
from sb3_hrlpc.pilots.populations import flawed_pilot_population, make_pilot, pilot_population, volunteer_population

__all__ = [
    "BiasedPilot",
    "DeterministicPilot",
    "FatiguePilot",
    "HeuristicPilot",
    "KeyboardPilot",
    "LaggyPilot",
    "NoisyPilot",
    "Pilot",
    "SensorPilot",
    "flawed_pilot_population",
    "gain_variants",
    "make_pilot",
    "pilot_population",
    "run_episode",
    "volunteer_population",
]
