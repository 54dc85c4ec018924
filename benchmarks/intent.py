"""Intent decoders' target error over time, per volunteer.

Every volunteer of ``volunteer_population()`` flies alone in ``SharedAutonomyEnv`` for N seeded episodes; each
decoder reads the recorded ``s*`` histories and its absolute target error ``|estimate - target|`` (observation
units; the target range is [-0.5, 0.5], the pad's half-width 0.2) is averaged, at each step, over the episodes
still running. Decoders:

- ``prior_mean``: always 0, the centre of the range (the floor);
- ``lstm``: the paper's LSTM, trained here on ``pilot_population()`` rollouts (saved to ``lstm_decoder.pt``);
- ``bayes_expert``: Bayesian inference with the default expert ``HeuristicPilot()`` as pilot model, eps 0.3;
- ``bayes_population``: joint Bayesian inference over (pilot of ``pilot_population()``, target), eps 0.3,
  repeat probability 0.5.

Writes ``benchmarks/results/intent.csv``, ``intent.md`` and ``intent.png`` (and ``lstm_decoder.pt``)::

    python benchmarks/intent.py
"""

from __future__ import annotations

import argparse
import csv
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch as th

from sb3_hrlpc.pilots import HeuristicPilot, pilot_population, volunteer_population
from sb3_hrlpc.shared_control.intent import (
    BayesianIntentDecoder,
    IntentDecoder,
    PriorMeanDecoder,
    collect_pilot_rollouts,
    target_errors,
    train_lstm_decoder,
)

REPORT_STEPS = (0, 10, 25, 50, 100, 200)
RESULTS = Path(__file__).resolve().parent / "results"


def per_volunteer_curves(errors: np.ndarray, names: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Mean error and number of running episodes at every step, for each volunteer."""
    curves = {}
    for name in dict.fromkeys(names):
        rows = errors[names == name]
        alive = (~np.isnan(rows)).sum(axis=0)
        with np.errstate(invalid="ignore"):
            mean = np.where(alive > 0, np.nansum(rows, axis=0) / np.maximum(alive, 1), np.nan)
        curves[name] = (mean, alive)
    return curves


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Intent decoders' target error over time, per volunteer.")
    parser.add_argument("--train-episodes", type=int, default=600, help="pilot_population() rollouts for the LSTM")
    parser.add_argument("--epochs", type=int, default=40, help="LSTM training epochs")
    parser.add_argument("--hidden-size", type=int, default=64, help="LSTM hidden units")
    parser.add_argument("--episodes", type=int, default=40, help="episodes per volunteer")
    parser.add_argument("--train-seed", type=int, default=0, help="LSTM rollouts use seeds train_seed + i")
    parser.add_argument("--test-seed", type=int, default=100_000, help="volunteer episodes use test_seed + i")
    parser.add_argument("--out", type=Path, default=RESULTS, help="results folder")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    command = shlex.join(["python", "benchmarks/intent.py", *(sys.argv[1:] if argv is None else argv)])
    horizon = max(REPORT_STEPS) + 1
    start = time.perf_counter()

    lstm, history = train_lstm_decoder(
        pilot_population(),
        n_episodes=args.train_episodes,
        seed=args.train_seed,
        epochs=args.epochs,
        hidden_size=args.hidden_size,
        max_steps=300,
    )
    train_seconds = time.perf_counter() - start
    lstm.save(args.out / "lstm_decoder.pt")

    volunteers = volunteer_population()
    n_test = args.episodes * len(volunteers)
    data = collect_pilot_rollouts(
        volunteers, n_test, seed=args.test_seed, max_steps=horizon, progress_bar=True, description="volunteers"
    )
    decoders: dict[str, IntentDecoder] = {
        "prior_mean": PriorMeanDecoder(),
        "lstm": lstm,
        "bayes_expert": BayesianIntentDecoder(HeuristicPilot(), epsilon=0.3),
        "bayes_population": BayesianIntentDecoder(pilot_population(), epsilon=0.3, repeat_probability=0.5),
    }
    curves, decode_seconds = {}, {}
    for name, decoder in decoders.items():
        tic = time.perf_counter()
        curves[name] = per_volunteer_curves(target_errors(decoder, data), data.pilot_names)
        decode_seconds[name] = time.perf_counter() - tic
    volunteer_names = list(curves["prior_mean"])

    with open(args.out / "intent.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["decoder", "volunteer", "step", "mean_abs_error", "n_episodes"])
        for name, by_volunteer in curves.items():
            for volunteer, (mean, alive) in by_volunteer.items():
                for step in REPORT_STEPS:
                    writer.writerow([name, volunteer, step, f"{mean[step]:.5f}", int(alive[step])])

    def average(name: str) -> np.ndarray:  # mean over volunteers (of those with a running episode)
        return np.nanmean(np.stack([mean for mean, _ in curves[name].values()]), axis=0)

    total_seconds = time.perf_counter() - start
    lines = [
        "# Intent decoders: target error over time",
        "",
        f"Command: `{command}` ({total_seconds:.0f} s on one CPU thread, of which {train_seconds:.0f} s LSTM "
        "rollouts and training).",
        "",
        f"Volunteers: the {len(volunteers)} of `volunteer_population()`, {args.episodes} episodes each, flying alone "
        f"in `SharedAutonomyEnv`; episode i (volunteer i mod {len(volunteers)}) is reset with seed "
        f"{args.test_seed} + i. Error: |estimate - target| in observation units (target range [-0.5, 0.5], pad "
        "half-width 0.2), averaged over the episodes still running at that step, then over volunteers.",
        "",
        f"LSTM: hidden {args.hidden_size}, trained on {args.train_episodes} `pilot_population()` rollouts (seeds "
        f"{args.train_seed} + i, truncated to 300 steps), {args.epochs} epochs, {history.n_held_out} held out: "
        f"held-out error {history.initial_held_out_error:.3f} untrained -> {history.final_held_out_error:.3f}. "
        "Saved as `lstm_decoder.pt`.",
        "",
        "Decoders: `prior_mean` (always 0), `lstm` (the paper's), `bayes_expert` (grid of 41 targets, "
        "`HeuristicPilot()` model, eps 0.3), `bayes_population` (joint posterior over the 10 pilots of "
        "`pilot_population()` x 41 targets, eps 0.3, repeat probability 0.5).",
        "",
        "## Mean absolute target error, averaged over volunteers",
        "",
        "| decoder | " + " | ".join(f"step {s}" for s in REPORT_STEPS) + " | decode time (s) |",
        "|---|" + "---:|" * (len(REPORT_STEPS) + 1),
    ]
    for name in decoders:
        mean = average(name)
        cells = " | ".join(f"{mean[s]:.3f}" for s in REPORT_STEPS)
        lines.append(f"| {name} | {cells} | {decode_seconds[name]:.1f} |")
    alive = np.sum([a for _, a in curves["prior_mean"].values()], axis=0)
    lines += [
        "",
        "Running episodes: " + ", ".join(f"step {s}: {alive[s]}" for s in REPORT_STEPS) + ". The curves jump "
        "where episodes end (the set of running episodes changes).",
    ]
    for step in (25, 100):
        lines += [
            "",
            f"## Per volunteer, step {step} (mean error; running episodes)",
            "",
            "| volunteer | " + " | ".join(decoders) + " | n |",
            "|---|" + "---:|" * (len(decoders) + 1),
        ]
        for volunteer in volunteer_names:
            cells = " | ".join(f"{curves[name][volunteer][0][step]:.3f}" for name in decoders)
            lines.append(f"| {volunteer} | {cells} | {curves['prior_mean'][volunteer][1][step]} |")
    lines += ["", "Plot: `intent.png`; all numbers: `intent.csv`.", ""]
    (args.out / "intent.md").write_text("\n".join(lines))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name in decoders:
        ax.plot(np.arange(horizon), average(name), label=name)
    ax.axhline(0.2, color="grey", linestyle=":", linewidth=1, label="pad half-width")
    ax.set_xlabel("step in episode")
    ax.set_ylabel("|target estimate - target| (obs units)")
    ax.set_title(f"Intent decoders over {len(volunteers)} volunteers x {args.episodes} episodes")
    ax.legend()
    fig.tight_layout()
    fig.savefig(args.out / "intent.png", dpi=120)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
