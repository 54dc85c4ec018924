"""Train the paper's LSTM intent decoder on rollouts of the pilot population and save it.

Each pilot of ``pilot_population()`` flies alone in ``SharedAutonomyEnv``; the LSTM learns to predict the hidden
target's x from the history of ``s* = [state; one-hot(pilot action)]``. Example::

    python examples/train_intent_decoder.py --episodes 600 --epochs 40 --out lstm.decoder.zip

Load it back with ``LSTMIntentDecoder.load("lstm.decoder.zip")`` (or ``IntentDecoder.load``).
"""

from __future__ import annotations

import argparse

import torch as th

from sb3_hrlpc.pilots import pilot_population
from sb3_hrlpc.shared_control.intent import train_lstm_decoder


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=600, help="rollout episodes (spread over the 10 pilots)")
    parser.add_argument("--epochs", type=int, default=40, help="passes over the training episodes")
    parser.add_argument("--hidden-size", type=int, default=64, help="LSTM hidden units")
    parser.add_argument("--max-steps", type=int, default=300, help="episodes are truncated to this many steps")
    parser.add_argument("--batch-size", type=int, default=16, help="episodes per gradient step")
    parser.add_argument("--learning-rate", type=float, default=3e-3, help="Adam learning rate")
    parser.add_argument("--held-out", type=float, default=0.2, help="fraction of episodes held out")
    parser.add_argument("--seed", type=int, default=0, help="seeds rollouts (episode i: seed + i) and training")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--out", default="lstm.decoder.zip", help="where to save the decoder")
    args = parser.parse_args(argv)

    th.set_num_threads(args.threads)
    decoder, history = train_lstm_decoder(
        pilot_population(),
        n_episodes=args.episodes,
        seed=args.seed,
        epochs=args.epochs,
        hidden_size=args.hidden_size,
        max_steps=args.max_steps,
        batch_size=args.batch_size,
        learning_rate=args.learning_rate,
        held_out_fraction=args.held_out,
    )
    decoder.save(args.out)
    print(
        f"held-out mean |target error|: {history.initial_held_out_error:.3f} untrained -> "
        f"{history.final_held_out_error:.3f} after {args.epochs} epochs "
        f"({history.n_train} training / {history.n_held_out} held-out episodes); saved to {args.out}"
    )


if __name__ == "__main__":
    main()
