"""HRLPC: constrained QR-DQN members on one replay buffer, a UCB scheduler and member elimination.

One member per policy constraint ``C_k``, all computed as one batched ensemble. Before each episode a UCB bandit
(:class:`~sb3_hrlpc.hrlpc.scheduler.UCBScheduler`, run by :class:`UCBSchedulerCallback`) picks the exploring member;
after each episode every learning member trains on the same batch (summed QR-DQN losses, bootstrap over
:meth:`HRLPC.bootstrap_masks`); then the explorer's TD error ``delta_tau^k`` is stored and
:class:`~sb3_hrlpc.hrlpc.elimination.EliminationRule` eliminates stable members beaten by a strictly looser one.
The levers for loose members (``min_explore_share``, ``bootstrap="supported"``, ``conservative_weight``) are
measured in ``docs/results.md``.

Files: ``hrlpc.py`` the algorithm, ``base.py`` the rollouts, ``episodes.py`` episode bookkeeping, ``loss.py``
bootstrap, loss and TD error, ``scheduler.py`` the bandit, ``elimination.py`` the rule, ``members.py`` member
records, ``policies.py`` the ensemble, ``checks.py`` argument checks. ``R_task``/``R_feedback`` come from the env
(``envs.wrappers.HumanFeedback``); the constraints live in ``sb3_hrlpc/constraints/``.
"""

from sb3_hrlpc.hrlpc.hrlpc import HRLPC
from sb3_hrlpc.hrlpc.members import MemberRecord
from sb3_hrlpc.hrlpc.policies import HRLPCPolicy, MlpPolicy
from sb3_hrlpc.hrlpc.scheduler import UCBSchedulerCallback

__all__ = ["HRLPC", "HRLPCPolicy", "MemberRecord", "MlpPolicy", "UCBSchedulerCallback"]
