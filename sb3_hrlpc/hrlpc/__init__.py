"""HRLPC: several constrained QR-DQN members on one replay buffer, a UCB scheduler and member elimination.

One *member* per policy constraint ``C_k``: a QR-DQN quantile network with its own target network that only ever
takes, and bootstraps over, the actions its constraint allows. All members share one replay buffer and are computed
as one batched ensemble (:class:`~sb3_hrlpc.hrlpc.policies.QuantileEnsemble`).

**Rollouts.** Before each episode (per env) a UCB bandit
(:class:`~sb3_hrlpc.hrlpc.scheduler.UCBScheduler`) picks the exploring member among the active ones; that
member acts epsilon-greedily among *its* allowed actions (random allowed actions before
``learning_starts``). The bandit runs as an SB3 callback,
:class:`~sb3_hrlpc.hrlpc.scheduler.UCBSchedulerCallback`, which ``learn`` puts in front of the user's
callbacks: at each episode end it credits the return to the exploring member and picks the env's next
one. Each stored transition stays with the member that took the action.

**Updates.** By default after each episode (``train_freq=(1, "episode")``, ``gradient_steps=-1``: as many
gradient steps as env steps collected), as the paper does; any SB3 ``train_freq``/``gradient_steps`` works
(several envs need a ``"step"`` unit, as everywhere in SB3). Every learning member trains on the same
sampled batch; the loss is the *sum* over members of each member's QR-DQN quantile Huber loss, so a
member's effective learning rate does not depend on ``K``. Bootstrap: ``r + gamma^n (1 - done)
Z^k_target(s', a*)`` with ``a* = argmax`` over ``C_k(s')`` of the mean quantile (of the online net when
``double_q``), over the actions :meth:`HRLPC.bootstrap_masks` gives for the sampled next observations
(``C_k(s')``; with ``bootstrap="supported"`` only those some *other* active member also allows in ``s'``, which the
shared buffer's data can support).

**TD error and elimination.** After the update that follows an episode, the exploring member's TD error on
that episode, ``delta_tau^k = mean |r + gamma (1 - done) max_{a' in C_k(s')} Q^k(s', a') - Q^k(s, a)|``
(online net, mean over quantiles, one-step), divided by a scale (``td_error_scale``: by default the range of the
one-step rewards in the buffer; or the episode's mean ``|Q^k(s, a)|``; or the bandit's return scale ``high - low``),
is stored in the member's ``td_errors``; then
:class:`~sb3_hrlpc.hrlpc.elimination.EliminationRule` eliminates members that are stable and beaten by a
strictly looser active member. Eliminated members neither explore nor learn (their rows stay in the
stacked tensors, frozen).

**Loose members.** UCB alone gives a member whose first returns are poor only ``O(log t)`` episodes; the options
``min_explore_share`` (an exploration floor in the bandit), ``bootstrap="supported"`` and ``conservative_weight``
(a conservative-Q term) are the levers that let loose members learn from a buffer their tighter peers mostly fill
(measured in ``docs/results.md``).

Where the parts live: ``hrlpc.py`` the algorithm (:class:`HRLPC`: its parameters, the networks, ``predict``, the
target-network and epsilon updates, ``train``, the TD errors and elimination, saving), ``base.py`` its base class
:class:`~sb3_hrlpc.hrlpc.base.EpisodicEnsembleAlgorithm` (the rollouts: the member picked for each episode, acting,
storing, the episode hooks, seeding, and the member queries), ``episodes.py`` the episode bookkeeping, ``loss.py`` the
bootstrap masks and targets, the loss and optimiser step, and the TD error and its scale, ``scheduler.py`` the bandit
and its callback, ``elimination.py`` the elimination rule, ``members.py`` the member records and registry helpers,
``policies.py`` the ensemble and its epsilon-greedy allowed actions, ``checks.py`` the argument checks.

Outside this folder: the reward ``R = R_task + R_feedback`` comes from the env (``R_task``:
``envs/lunar_lander_target.py``; ``R_feedback``, the human's verdict at the episode's end:
``envs.wrappers.HumanFeedback``), and HRLPC only counts the feedback given (``info["feedback_given"]``, in the
bandit's callback). HRLPC does not use :class:`~sb3_hrlpc.MaskableQRDQN` or its replay buffer: the masks of ``s'``
are computed from the constraints on each sampled batch (``loss.bootstrap_masks``). The constraints and their
looser-than relation are in ``sb3_hrlpc/constraints/``.
"""

from sb3_hrlpc.hrlpc.hrlpc import HRLPC
from sb3_hrlpc.hrlpc.members import MemberRecord
from sb3_hrlpc.hrlpc.policies import HRLPCPolicy, MlpPolicy
from sb3_hrlpc.hrlpc.scheduler import UCBSchedulerCallback

__all__ = ["HRLPC", "HRLPCPolicy", "MemberRecord", "MlpPolicy", "UCBSchedulerCallback"]
