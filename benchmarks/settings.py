"""Hyperparameters shared by every benchmark that puts HRLPC beside sb3-contrib's QRDQN (one definition, so the
comparison stays like for like). QRDQN's own defaults differ (epsilon schedule, batch, train_freq, target interval):
they are set explicitly to HRLPC's here."""

from typing import Any

PEER_KWARGS: dict[str, Any] = dict(
    learning_rate=1e-4,
    buffer_size=100_000,
    learning_starts=1000,
    batch_size=64,
    tau=1.0,
    gamma=0.99,
    train_freq=(1, "episode"),
    gradient_steps=-1,
    target_update_interval=4,
    exploration_fraction=0.1,
    exploration_initial_eps=1.0,
    exploration_final_eps=0.05,
    device="cpu",
)
NET_ARCH = [128, 128]
N_QUANTILES = 25
