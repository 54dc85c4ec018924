"""The populations of simulated humans: 10 pilots of graded skill, 5 flawed pilots and 12 test-time volunteers.

Each call returns fresh pilots in a fixed order (best first; measured: ``docs/pilots.md``); :func:`make_pilot`
builds any member by name.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

from sb3_hrlpc.pilots.base import Pilot
from sb3_hrlpc.pilots.heuristic import HeuristicPilot
from sb3_hrlpc.pilots.mistakes import BiasedPilot, FatiguePilot, LaggyPilot, NoisyPilot


class PilotSpec(NamedTuple):
    """How to build one pilot of a population: its name, a few words on its kind, and ``build(name)``."""

    name: str
    description: str
    build: Callable[[str], Pilot]


def _sluggish(name: str) -> HeuristicPilot:
    return HeuristicPilot(name, angle_gain=0.3, spin_gain=0.5, sink_gain=0.4)


def _hasty(name: str) -> HeuristicPilot:
    return HeuristicPilot(name, position_gain=1.2, max_speed=0.5, max_tilt=0.5, sink_gain=0.5)


PILOT_SPECS: tuple[PilotSpec, ...] = (
    PilotSpec("pilot_01_expert", "the default expert", lambda n: HeuristicPilot(n)),
    PilotSpec(
        "pilot_02_noisy",
        "gentler expert, random action w.p. 0.15",
        lambda n: NoisyPilot(HeuristicPilot(n, position_gain=0.8, max_tilt=0.3), 0.15, name=n),
    ),
    PilotSpec("pilot_03_wobbly", "expert with weak attitude damping", lambda n: HeuristicPilot(n, spin_gain=0.3)),
    PilotSpec(
        "pilot_04_aims_left",
        "expert aiming 0.15 left of the target",
        lambda n: BiasedPilot(HeuristicPilot(n), -0.15, name=n),
    ),
    PilotSpec(
        "pilot_05_aims_right",
        "expert aiming 0.25 right of the target",
        lambda n: BiasedPilot(HeuristicPilot(n), 0.25, name=n),
    ),
    PilotSpec("pilot_06_hasty", "fast, steep approach, soft braking", _hasty),
    PilotSpec("pilot_07_sluggish", "weak attitude and height gains", _sluggish),
    PilotSpec(
        "pilot_08_laggy",
        "stiff expert, repeats its last action w.p. 0.8",
        lambda n: LaggyPilot(HeuristicPilot(n, velocity_gain=2.0, max_tilt=0.3), 0.8, name=n),
    ),
    PilotSpec("pilot_09_late", "reacts late (threshold 0.2)", lambda n: HeuristicPilot(n, threshold=0.2)),
    PilotSpec("pilot_10_hard_lander", "barely brakes its fall", lambda n: HeuristicPilot(n, sink_gain=0.3)),
)

VOLUNTEER_SPECS: tuple[PilotSpec, ...] = (
    PilotSpec(
        "volunteer_01_steady",
        "gentle expert, noisy 0.05",
        lambda n: NoisyPilot(HeuristicPilot(n, max_speed=0.2, hover_gain=0.8), 0.05, name=n),
    ),
    PilotSpec("volunteer_02_hesitant", "expert, laggy 0.5", lambda n: LaggyPilot(HeuristicPilot(n), 0.5, name=n)),
    PilotSpec(
        "volunteer_03_jittery",
        "eager expert, noisy 0.15 (Reddy's noisy)",
        lambda n: NoisyPilot(HeuristicPilot(n, position_gain=0.8), 0.15, name=n),
    ),
    PilotSpec(
        "volunteer_04_laggy",
        "expert, laggy 0.8 (Reddy's laggy)",
        lambda n: LaggyPilot(HeuristicPilot(n, spin_gain=1.2), 0.8, name=n),
    ),
    PilotSpec(
        "volunteer_05_tiring",
        "expert, swapped-steering bursts growing with time",
        lambda n: FatiguePilot(HeuristicPilot(n), 0.003, fatigue_growth=0.01, name=n),
    ),
    PilotSpec(
        "volunteer_06_aims_right",
        "expert aiming 0.18 right, noisy 0.05",
        lambda n: NoisyPilot(BiasedPilot(HeuristicPilot(n), 0.18), 0.05, name=n),
    ),
    PilotSpec(
        "volunteer_07_distracted",
        "wobbly expert, bursts of flying away from the pad",
        lambda n: FatiguePilot(HeuristicPilot(n, spin_gain=0.3), 0.02, fatigue_growth=0.01, mode="mirror", name=n),
    ),
    PilotSpec(
        "volunteer_08_clumsy",
        "sluggish, laggy 0.3, noisy 0.1",
        lambda n: NoisyPilot(LaggyPilot(_sluggish(n), 0.3), 0.1, name=n),
    ),
    PilotSpec(
        "volunteer_09_aims_left_laggy",
        "expert aiming 0.22 left, laggy 0.5",
        lambda n: LaggyPilot(BiasedPilot(HeuristicPilot(n), -0.22), 0.5, name=n),
    ),
    PilotSpec(
        "volunteer_10_hasty_tiring", "hasty, swapped-steering bursts", lambda n: FatiguePilot(_hasty(n), 0.01, name=n)
    ),
    PilotSpec(
        "volunteer_11_late_noisy",
        "reacts late, noisy 0.3",
        lambda n: NoisyPilot(HeuristicPilot(n, threshold=0.2), 0.3, name=n),
    ),
    PilotSpec(
        "volunteer_12_novice",
        "hard lander, laggy 0.7, noisy 0.2",
        lambda n: NoisyPilot(LaggyPilot(HeuristicPilot(n, sink_gain=0.3), 0.7), 0.2, name=n),
    ),
)


FLAWED_PILOT_SPECS: tuple[PilotSpec, ...] = (
    PilotSpec(
        "flawed_01_overcorrects",
        "stiff attitude loop, little damping: rocks on the way down",
        lambda n: HeuristicPilot(n, angle_gain=2.5, spin_gain=0.3),
    ),
    PilotSpec(
        "flawed_02_weak_brake", "brakes its fall too weakly (sink gain 0.4)", lambda n: HeuristicPilot(n, sink_gain=0.4)
    ),
    PilotSpec(
        "flawed_03_aims_wide",
        "believes the pad is 0.28 right of where it is",
        lambda n: HeuristicPilot(n, aim_offset=0.28),
    ),
    PilotSpec("flawed_04_late", "reacts late (threshold 0.2)", lambda n: HeuristicPilot(n, threshold=0.2)),
    PilotSpec(
        "flawed_05_timid",
        "timid descent: brakes hard, hardly wants to go down",
        lambda n: HeuristicPilot(n, altitude_gain=0.1, sink_gain=2.0),
    ),
)


def pilot_population() -> list[Pilot]:
    """Return the 10 pilots of graded skill whose ``intended_action`` builds the constraints (the paper's 10
    policies), best first."""
    return [spec.build(spec.name) for spec in PILOT_SPECS]


def flawed_pilot_population() -> list[Pilot]:
    """Return the 5 :class:`~sb3_hrlpc.pilots.HeuristicPilot` s whose intended policies are each flawed
    differently: a constraint population with no expert."""
    return [spec.build(spec.name) for spec in FLAWED_PILOT_SPECS]


def volunteer_population() -> list[Pilot]:
    """Return the 12 simulated test-time humans (the paper's 12 volunteers), of varied skill and mistakes."""
    return [spec.build(spec.name) for spec in VOLUNTEER_SPECS]


#: Every named population's recipes, in the order :func:`make_pilot` searches them.
ALL_SPECS: tuple[PilotSpec, ...] = PILOT_SPECS + FLAWED_PILOT_SPECS + VOLUNTEER_SPECS


def make_pilot(name: str) -> Pilot:
    """Build a fresh pilot of any named population by its name (e.g. ``"pilot_04_aims_left"``).

    :raises KeyError: if no population member has that name (the message lists the known names)
    """
    for spec in ALL_SPECS:
        if spec.name == name:
            return spec.build(spec.name)
    raise KeyError(
        f"No pilot named {name!r} in pilot_population(), flawed_pilot_population() or volunteer_population(); "
        f"known names: {', '.join(spec.name for spec in ALL_SPECS)}."
    )
