"""HRLPC: constrained QR-DQN members on one replay buffer, a UCB scheduler and member elimination.

Before each episode a UCB bandit picks the exploring member; after it every learning member trains on the same
batch; then the explorer's TD error ``delta_tau^k`` is stored and stable members beaten by a strictly looser one
are eliminated. Files: ``hrlpc.py`` the algorithm, ``base.py`` the rollouts, ``episodes.py`` episode bookkeeping,
``loss.py`` bootstrap, loss and TD error, ``scheduler.py`` the bandit, ``elimination.py`` the rule, ``members.py``
member records, ``policies.py`` the ensemble, ``checks.py`` argument checks. Measured: ``docs/results.md``.
"""

from sb3_hrlpc.hrlpc.hrlpc import HRLPC
from sb3_hrlpc.hrlpc.members import MemberRecord
from sb3_hrlpc.hrlpc.policies import HRLPCPolicy, MlpPolicy
from sb3_hrlpc.hrlpc.scheduler import UCBSchedulerCallback

__all__ = ["HRLPC", "HRLPCPolicy", "MemberRecord", "MlpPolicy", "UCBSchedulerCallback"]
