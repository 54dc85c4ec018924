"""Hyperparameters shared by every benchmark that puts HRLPC beside sb3-contrib's QRDQN (one definition, so the
comparison stays like for like).

The learner's settings come from :func:`sb3_hrlpc.hrlpc.learner_settings`: ``"tuned"`` (the default of
``hrlpc train`` and of the benchmarks) or ``"paper"`` (the paper's Table 1; ``--paper-settings`` where a benchmark
has that flag). The rest (buffer, warm-up, hard target copies, updates after each episode, epsilon from 1, CPU)
is the same for both. QRDQN's own defaults differ (epsilon schedule, batch, train_freq, target interval): they are
set explicitly to HRLPC's here. QRDQN takes ``n_quantiles`` inside ``policy_kwargs``, HRLPC as its own argument:
:func:`hrlpc_kwargs` and :func:`qrdqn_kwargs` give each its form.

``PEER_KWARGS``, ``NET_ARCH`` and ``N_QUANTILES`` are the default (tuned) learner's; ``PAPER_PEER_KWARGS`` the
paper's.
"""

from __future__ import annotations

from typing import Any

from sb3_hrlpc.hrlpc.learner_settings import DEFAULT_LEARNER, learner_settings

#: What every learner shares, whatever its named settings.
COMMON_KWARGS: dict[str, Any] = dict(
    buffer_size=100_000,
    learning_starts=1000,
    tau=1.0,
    train_freq=(1, "episode"),
    gradient_steps=-1,
    exploration_initial_eps=1.0,
    device="cpu",
)


def peer_kwargs(learner: str = DEFAULT_LEARNER) -> dict[str, Any]:
    """The keyword arguments both HRLPC and QRDQN take, for the named learner settings (without the network's
    ``n_quantiles`` and ``policy_kwargs``: see :func:`hrlpc_kwargs` and :func:`qrdqn_kwargs`).

    :param learner: ``"tuned"`` or ``"paper"`` (:data:`sb3_hrlpc.hrlpc.learner_settings.LEARNER_SETTINGS`)
    """
    settings = learner_settings(learner)
    settings.pop("n_quantiles")
    settings.pop("policy_kwargs")
    return {**COMMON_KWARGS, **settings}


def net_arch(learner: str = DEFAULT_LEARNER) -> list[int]:
    """The hidden layers of the named learner settings.

    :param learner: ``"tuned"`` or ``"paper"``
    """
    return list(learner_settings(learner)["policy_kwargs"]["net_arch"])


def n_quantiles(learner: str = DEFAULT_LEARNER) -> int:
    """The number of quantiles of the named learner settings.

    :param learner: ``"tuned"`` or ``"paper"``
    """
    return int(learner_settings(learner)["n_quantiles"])


def hrlpc_kwargs(learner: str = DEFAULT_LEARNER) -> dict[str, Any]:
    """HRLPC's keyword arguments for the named learner settings (``n_quantiles`` as its own argument).

    :param learner: ``"tuned"`` or ``"paper"``
    """
    return {**COMMON_KWARGS, **learner_settings(learner)}


def qrdqn_kwargs(learner: str = DEFAULT_LEARNER) -> dict[str, Any]:
    """``sb3_contrib.QRDQN``'s keyword arguments for the named learner settings (``n_quantiles`` inside
    ``policy_kwargs``).

    :param learner: ``"tuned"`` or ``"paper"``
    """
    return {
        **peer_kwargs(learner),
        "policy_kwargs": dict(net_arch=net_arch(learner), n_quantiles=n_quantiles(learner)),
    }


def describe(learner: str = DEFAULT_LEARNER) -> str:
    """One line saying what the named learner settings are, for a benchmark's report.

    :param learner: ``"tuned"`` or ``"paper"``
    """
    kwargs = peer_kwargs(learner)
    rate = kwargs["learning_rate"]
    if callable(rate):
        rate_text = f"lr {rate(1.0):g} decaying linearly to {rate(0.0):g}"
    else:
        rate_text = f"lr {rate:g}"
    layers = "x".join(str(n) for n in net_arch(learner))
    return (
        f"learner settings {learner!r} (sb3_hrlpc.hrlpc.learner_settings): {layers}, n_quantiles="
        f"{n_quantiles(learner)}, {rate_text}, batch {kwargs['batch_size']}, gamma {kwargs['gamma']:g}, target "
        f"copied every {kwargs['target_update_interval']} step(s), epsilon 1 -> {kwargs['exploration_final_eps']:g} "
        f"over {kwargs['exploration_fraction']:.0%} of the run, updates after each episode (one gradient step per env "
        "step)"
    )


PEER_KWARGS: dict[str, Any] = peer_kwargs()
NET_ARCH: list[int] = net_arch()
N_QUANTILES: int = n_quantiles()
PAPER_PEER_KWARGS: dict[str, Any] = peer_kwargs("paper")
