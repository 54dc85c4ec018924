"""sb3_hrlpc: human-in-the-loop reinforcement learning with policy constraints for shared autonomy.

``import sb3_hrlpc`` registers ``sb3_hrlpc/LunarLanderTarget-v0``; the algorithms are imported on first use (so that
``hrlpc --help`` answers without loading torch).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from gymnasium.envs.registration import register

from sb3_hrlpc.common.layout import MAX_EPISODE_STEPS
from sb3_hrlpc.version import __version__

if TYPE_CHECKING:
    from sb3_hrlpc.hrlpc import HRLPC
    from sb3_hrlpc.qrdqn_mask import MaskableQRDQN
    from sb3_hrlpc.shared_control.policy import SharedControlPolicy

register(
    id="sb3_hrlpc/LunarLanderTarget-v0",
    entry_point="sb3_hrlpc.envs.lunar_lander_target:LunarLanderTarget",
    # the env counts the same limit itself, to report the outcome "timeout"; the spec shows it to Gymnasium and SB3
    max_episode_steps=MAX_EPISODE_STEPS,
)

#: Where each public name is defined (imported on first use).
_LAZY = {
    "HRLPC": "sb3_hrlpc.hrlpc",
    "MaskableQRDQN": "sb3_hrlpc.qrdqn_mask",
    "SharedControlPolicy": "sb3_hrlpc.shared_control.policy",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value  # imported once
        return value
    raise AttributeError(f"module 'sb3_hrlpc' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_LAZY])


__all__ = ["HRLPC", "MaskableQRDQN", "SharedControlPolicy", "__version__"]
