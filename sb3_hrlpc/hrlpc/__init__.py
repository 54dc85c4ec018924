"""HRLPC: several constrained QR-DQN members on one replay buffer, a UCB scheduler and member elimination."""

from sb3_hrlpc.hrlpc.elimination import Elimination, EliminationRule
from sb3_hrlpc.hrlpc.hrlpc import HRLPC
from sb3_hrlpc.hrlpc.members import MemberRecord, members_table
from sb3_hrlpc.hrlpc.policies import EnsembleLinear, HRLPCPolicy, MlpPolicy, QuantileEnsemble
from sb3_hrlpc.hrlpc.scheduler import UCBScheduler, UCBSchedulerCallback

__all__ = [
    "HRLPC",
    "Elimination",
    "EliminationRule",
    "EnsembleLinear",
    "HRLPCPolicy",
    "MemberRecord",
    "MlpPolicy",
    "QuantileEnsemble",
    "UCBScheduler",
    "UCBSchedulerCallback",
    "members_table",
]
