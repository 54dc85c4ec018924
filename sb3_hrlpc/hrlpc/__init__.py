"""HRLPC: constrained QR-DQN members on one replay buffer, a UCB scheduler and member elimination.

A UCB bandit picks each episode's exploring member; after it every learning member trains on the same batch, the
explorer's TD error ``delta_tau^k`` is stored and stable members beaten by a strictly looser one are eliminated
(:class:`HRLPC`; ``base.py`` holds the rollouts, ``loss.py`` the maths; measured: ``docs/results.md``).
"""

from sb3_hrlpc.hrlpc.hrlpc import HRLPC
from sb3_hrlpc.hrlpc.members import MemberRecord
from sb3_hrlpc.hrlpc.policies import HRLPCPolicy, MlpPolicy
from sb3_hrlpc.hrlpc.scheduler import UCBSchedulerCallback

__all__ = ["HRLPC", "HRLPCPolicy", "MemberRecord", "MlpPolicy", "UCBSchedulerCallback"]
