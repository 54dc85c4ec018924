"""The pilot groups of the benchmarks, by name: the project's own and the outside designs held out from them.

- ``knowledge``: the 10 knowledge pilots of ``pilot_population()`` (the tuning pilots of the arbitration benchmarks);
- ``volunteers`` and ``surrogates``: the 12 volunteers and the literature's 4 surrogates (the test pilots);
- ``held_out`` .. ``held_out_5``: outside designs and their laggy / noisy variants (``intent.py``'s Gymnasium
  heuristic and glide-slope pilot, ``outside_pilots_3.py``'s planner, ``outside_pilots_4.py``'s phase pilot and
  ``outside_pilots_5.py``'s design), each written without reading the decoders.

Every call builds fresh pilots.
"""

from __future__ import annotations

from collections.abc import Callable


def _held_out() -> list:
    from intent import held_out_pilots  # benchmarks/intent.py

    return held_out_pilots()


def _held_out_2() -> list:
    from intent import held_out_pilots_2  # benchmarks/intent.py

    return held_out_pilots_2()


def _held_out_3() -> list:
    from outside_pilots_3 import held_out_pilots_3  # benchmarks/outside_pilots_3.py

    return held_out_pilots_3()


def _held_out_4() -> list:
    from outside_pilots_4 import held_out_pilots_4  # benchmarks/outside_pilots_4.py

    return held_out_pilots_4()


def _held_out_5() -> list:
    from outside_pilots_5 import held_out_pilots_5  # benchmarks/outside_pilots_5.py

    return held_out_pilots_5()


def _knowledge() -> list:
    from sb3_hrlpc.pilots import pilot_population

    return pilot_population()


def _volunteers() -> list:
    from sb3_hrlpc.pilots import volunteer_population

    return volunteer_population()


def _surrogates() -> list:
    from shared_control import surrogate_pilots  # benchmarks/shared_control.py

    return surrogate_pilots()


#: Builders of the groups, by name.
PILOT_GROUPS: dict[str, Callable[[], list]] = {
    "knowledge": _knowledge,
    "volunteers": _volunteers,
    "surrogates": _surrogates,
    "held_out": _held_out,
    "held_out_2": _held_out_2,
    "held_out_3": _held_out_3,
    "held_out_4": _held_out_4,
    "held_out_5": _held_out_5,
}


#: The groups every decoder benchmark reports: the project's volunteers and the five outside designs.
DECODING_GROUPS = ("volunteers", "held_out", "held_out_2", "held_out_3", "held_out_4", "held_out_5")


def pilots_of(groups: list[str]) -> list:
    """Fresh pilots of the named groups, in order."""
    unknown = [g for g in groups if g not in PILOT_GROUPS]
    if unknown:
        raise ValueError(f"Unknown pilot groups {unknown}; choose from {sorted(PILOT_GROUPS)}.")
    return [pilot for group in groups for pilot in PILOT_GROUPS[group]()]
