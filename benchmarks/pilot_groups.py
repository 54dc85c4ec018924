"""The pilot groups of the benchmarks, by name: the project's own and the outside designs held out from them.

- ``knowledge``: the 10 knowledge pilots of ``pilot_population()`` (the tuning pilots of the arbitration benchmarks);
- ``volunteers`` and ``surrogates``: the 12 volunteers and the literature's 4 surrogates (the test pilots);
- ``held_out`` .. ``held_out_5``: the outside designs of ``benchmarks/outside_pilots.py`` (Gymnasium's heuristic,
  the glide-slope pilot, the planner, the phase pilot and the gaze pilot) and their laggy / noisy variants, each
  written without reading the decoders.

Every call builds fresh pilots.
"""

from __future__ import annotations

from collections.abc import Callable

from benchmarks.outside_pilots import (
    held_out_pilots,
    held_out_pilots_2,
    held_out_pilots_3,
    held_out_pilots_4,
    held_out_pilots_5,
)
from sb3_hrlpc.pilots import HeuristicPilot, LaggyPilot, NoisyPilot, pilot_population, volunteer_population


def surrogate_pilots() -> list:
    """The literature's surrogate pilots, built on the default expert."""
    return [
        LaggyPilot(HeuristicPilot("x"), 0.85, name="surrogate_laggy_0.85 (Yoneda)"),
        LaggyPilot(HeuristicPilot("x"), 0.8, name="surrogate_laggy_0.8 (Reddy)"),
        NoisyPilot(HeuristicPilot("x"), 0.3, name="surrogate_noisy_0.3 (Yoneda)"),
        NoisyPilot(HeuristicPilot("x"), 0.15, name="surrogate_noisy_0.15 (Reddy)"),
    ]


#: Builders of the groups, by name.
PILOT_GROUPS: dict[str, Callable[[], list]] = {
    "knowledge": pilot_population,
    "volunteers": volunteer_population,
    "surrogates": surrogate_pilots,
    "held_out": held_out_pilots,
    "held_out_2": held_out_pilots_2,
    "held_out_3": held_out_pilots_3,
    "held_out_4": held_out_pilots_4,
    "held_out_5": held_out_pilots_5,
}


#: The groups every decoder benchmark reports: the project's volunteers and the five outside designs.
DECODING_GROUPS = ("volunteers", "held_out", "held_out_2", "held_out_3", "held_out_4", "held_out_5")


def pilots_of(groups: list[str]) -> list:
    """Fresh pilots of the named groups, in order.

    :param groups: names of :data:`PILOT_GROUPS`
    """
    unknown = [g for g in groups if g not in PILOT_GROUPS]
    if unknown:
        raise ValueError(f"Unknown pilot groups {unknown}; choose from {sorted(PILOT_GROUPS)}.")
    return [pilot for group in groups for pilot in PILOT_GROUPS[group]()]
